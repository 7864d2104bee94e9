"""The training machinery every trainer shares (CTTP and the T3 baseline).

    mesh = training_loop.make_mesh()
    step_fn = training_loop.jit_step(step, mesh)        # (state, batch) -> (state, metrics)
    result = training_loop.run(config, workdir, init_state=init, step_fn=step_fn,
                               data_iter=iter(grain_dataset), num_steps=steps,
                               prepare_batch=lambda b: shard_batch(b, mesh, keys), mesh=mesh)

`run` restores the newest orbax checkpoint of `workdir` (train state, grain
iterator state, config; a different config is refused) or initialises, then
steps, logs every `config.train.log_every_steps` (JSONL + TensorBoard, plus
what an optional `eval_hook(step, state)` returns) and checkpoints every
`config.train.checkpoint_every_steps`. A step must report metrics['loss'] and
metrics['nonfinite']; the step keeps its old state when nonfinite, and `run`
then stops with TrainingDiverged without saving, so the last good checkpoint
stays. With a deterministic step, a killed run resumes exactly.

`run_seeds` trains S runs that differ in their seed as one program: the step
is `jit_seeds_step` (jax.vmap over the stacked train states; each seed reads
its own input stream), while every run keeps its own workdir, checkpoints,
log and resumption, exactly as `run` alone would leave them.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import signal
import sys
import threading
import time
from typing import Any, Callable, Iterator, Mapping

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
from tqdm import tqdm

from cttp_jax import checkpointing
from cttp_jax import metrics_writer
from cttp_jax import run_record
from cttp_jax import timing

DATA_AXIS = "data"

EvalHook = Callable[[int, Any], "Mapping[str, float] | None"]


class TrainingDiverged(RuntimeError):
  """The loss or the gradients became NaN/inf; the last good checkpoint is kept."""


class TrainingInterrupted(RuntimeError):
  """SIGINT or SIGTERM stopped training at a step boundary, after a checkpoint."""

  def __init__(self, message: str, signum: int):
    super().__init__(message)
    self.exit_code = 128 + signum  # What the shell reports for a process the signal ended.


@contextlib.contextmanager
def _stop_on_signals():
  """Turns SIGINT / SIGTERM into a request (the returned list gets the signal number)
  that the loop honours at its next step boundary; the old handlers come back after.
  A second signal of the same kind ends the process at once, as without us."""
  requested: list[int] = []
  if threading.current_thread() is not threading.main_thread():
    yield requested
    return
  old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

  def handler(signum, frame):
    if requested:
      signal.signal(signum, old[signum])
      signal.raise_signal(signum)
      return
    requested.append(signum)

  for s in old:
    signal.signal(s, handler)
  try:
    yield requested
  finally:
    for s, h in old.items():
      signal.signal(s, h)


# ---- sharding: state replicated, batch split over the `data` axis ----

def make_mesh(devices=None) -> Mesh:
  devices = jax.devices() if devices is None else devices
  return Mesh(np.asarray(devices), (DATA_AXIS,))


def check_batch_divides(global_batch_size: int, mesh: Mesh) -> None:
  n = mesh.devices.size
  if global_batch_size % n:
    raise ValueError(f"global batch size {global_batch_size} is not divisible by the "
                     f"{n} devices of the mesh; choose a multiple of {n}")


def shard_batch(batch: Mapping[str, np.ndarray], mesh: Mesh, keys) -> dict[str, jax.Array]:
  """This process's slice of the global batch -> global arrays sharded on `data`."""
  sharding = NamedSharding(mesh, P(DATA_AXIS))
  return {k: jax.make_array_from_process_local_data(sharding, np.asarray(batch[k]))
          for k in keys}


def jit_step(step: Callable, mesh: Mesh):
  """jit(step) with the state replicated, the batch sharded and the state donated.

  Under jit a loss over the batch sees the *global* batch (every device, every host).
  """
  replicated = NamedSharding(mesh, P())
  return jax.jit(step, in_shardings=(replicated, NamedSharding(mesh, P(DATA_AXIS))),
                 out_shardings=(replicated, replicated), donate_argnums=0)


def keep_if_finite(new_state, state, loss, grad_norm):
  """(new_state, or the old state where loss or gradients are NaN/inf; nonfinite flag).

  The whole state is kept, step included, so no NaN ever reaches parameters
  or checkpoints.
  """
  finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
  kept = jax.tree.map(lambda new, old: jnp.where(finite, new, old), new_state, state)
  return kept, jnp.logical_not(finite)


def jit_seeds_step(step: Callable, mesh: Mesh):
  """jit(vmap(step)) over S seeds: (stacked states, batches [S, B, ...], active [S]).

  The states are stacked on a leading seed axis and replicated; each batch is
  sharded on its second (example) axis, so every seed's loss and BatchNorm
  still see their whole batch. A seed whose `active` is False keeps its state
  (a resumed seed waiting for the others, or one that diverged).
  """
  def masked(state, batch, active):
    new_state, metrics = step(state, batch)
    return jax.tree.map(lambda new, old: jnp.where(active, new, old), new_state, state), metrics

  replicated = NamedSharding(mesh, P())
  return jax.jit(jax.vmap(masked), in_shardings=(replicated, NamedSharding(mesh, P(None, DATA_AXIS)),
                                                 replicated),
                 out_shardings=(replicated, replicated), donate_argnums=0)


def shard_seed_batches(batches, mesh: Mesh, keys) -> dict[str, jax.Array]:
  """S host batches (None for a seed not stepping: any other's stands in) ->
  global [S, B, ...] arrays sharded on the example axis."""
  like = next(b for b in batches if b is not None)
  sharding = NamedSharding(mesh, P(None, DATA_AXIS))
  return {k: jax.make_array_from_process_local_data(
      sharding, np.stack([np.asarray((like if b is None else b)[k]) for b in batches]))
          for k in keys}


@jax.jit
def _stack(states):
  return jax.tree.map(lambda *x: jnp.stack(x), *states)


def stack_states(states, mesh: Mesh):
  """S train states -> one with a leading seed axis, replicated on the mesh."""
  return jax.device_put(_stack(list(states)), NamedSharding(mesh, P()))


@functools.partial(jax.jit, static_argnums=1)
def unstack_state(state, num_seeds: int) -> list:
  """The inverse of `stack_states`: one state per seed (one compiled call)."""
  return [jax.tree.map(lambda x, i=i: x[i], state) for i in range(num_seeds)]


# ---- the loop ----

@dataclasses.dataclass
class LoopResult:
  state: Any
  start_step: int
  last_metrics: dict[str, float]  # The last logged record ({} if nothing was logged).


@dataclasses.dataclass(eq=False)  # Lanes are compared by identity.
class _Lane:
  """One run of the loop (a seed, when several train together): its own workdir,
  config, data iterator, checkpoints, log and eval hook."""
  config: ml_collections.ConfigDict
  workdir: str
  data_iter: Iterator
  eval_hook: EvalHook | None
  manager: Any = None
  writer: Any = None
  start_step: int = 0
  last_saved: int = 0
  failure: str | None = None  # Why it stopped (its loss became NaN/inf).
  pending: list = dataclasses.field(default_factory=list)  # Its unchecked step metrics.


def _fetch(metrics_list, lane: int):
  """Device metrics of several steps -> lane `lane`'s host dicts (one sync). The
  metrics of seeds trained together have a leading seed axis; a lone run's are scalars."""
  host = jax.device_get(metrics_list)
  return [{k: float(np.atleast_1d(v)[lane]) for k, v in m.items()} for m in host]


def restore_or_init(manager, init_state: Callable[[], Any], data_iter, mesh: Mesh,
                    config: ml_collections.ConfigDict) -> tuple[Any, int]:
  """(state, step) of the newest checkpoint (data_iter restored too), else (init, 0)."""
  replicated = NamedSharding(mesh, P())
  abstract = jax.eval_shape(init_state)
  abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=replicated),
                          abstract)
  state, start_step = checkpointing.restore_latest(manager, abstract, data_iter, config,
                                                   move_damaged=jax.process_index() == 0)
  if state is None:
    return jax.device_put(init_state(), replicated), 0
  return state, start_step


def _log_record(lane: _Lane, host: list[dict[str, float]], done: int, window_s: float,
                window_steps: int, compile_s: float, sharing: int) -> dict[str, float]:
  """The logged record of a window. Seeds trained together share its seconds:
  each one's train_s is its share (window / `sharing`), and pairs_per_s its
  pairs over that share, so sums over runs and experiments/scaling.py's training
  seconds mean what they mean for runs trained alone."""
  train_s = window_s / sharing
  # train_s: this window's training seconds, beside eval_s (the eval hook's), so
  # the curves' share of a run's time can be read back from metrics.jsonl.
  record = dict(host[-1], step=done, compile_s=compile_s, train_s=train_s)
  if window_steps:
    record["pairs_per_s"] = window_steps * lane.config.train.global_batch_size / max(train_s, 1e-9)
  record["loss"] = float(np.mean([m["loss"] for m in host]))
  return record


def _run_eval_hook(lane: _Lane, done: int, state, record: dict) -> None:
  eval_start = time.perf_counter()
  extra = lane.eval_hook(done, state) if lane.eval_hook is not None else None
  if extra:
    record["eval_s"] = time.perf_counter() - eval_start
    clash = sorted(set(extra) & set(record))
    if clash:
      raise ValueError(f"eval_hook returned metric names the training step uses: {clash}")
    record.update({k: float(v) for k, v in extra.items()})


def _check(lane: _Lane, index: int, upto_step: int):
  """Lane's pending metrics on the host, emptied; marks the lane failed (and
  returns None) if one of its steps saw a NaN/inf."""
  host, lane.pending = _fetch(lane.pending, index), []
  bad = [m for m in host if m["nonfinite"]]
  if bad:
    lane.failure = (
        f"loss or gradients became NaN/inf (loss={bad[0]['loss']}) before step {upto_step}; "
        f"training stopped. The last good checkpoint (step {lane.last_saved}) is kept in "
        f"{checkpointing.checkpoint_dir(lane.workdir)}.")
    return None
  return host


def run(config: ml_collections.ConfigDict, workdir: str, *, init_state: Callable[[], Any],
        step_fn: Callable, data_iter: Iterator, num_steps: int,
        prepare_batch: Callable[[Any], Any], mesh: Mesh, eval_hook: EvalHook | None = None,
        desc: str = "train") -> LoopResult:
  """Trains (or resumes, or skips a finished) run in `workdir` for `num_steps` steps.

  `init_state()` builds the initial state (also traced for the checkpoint's
  shapes); `prepare_batch` turns a host batch from `data_iter` into the
  step's input. Reads config.train.{log_every_steps, checkpoint_every_steps,
  keep_checkpoints, global_batch_size}.
  """
  lane = _Lane(config, workdir, data_iter, eval_hook)
  return _run_lanes([lane], [init_state], step_fn=lambda state, batch, _: step_fn(state, batch),
                    prepare_batch=lambda batches: prepare_batch(batches[0]),
                    stack=lambda states: states[0], unstack=lambda state: [state],
                    num_steps=num_steps, mesh=mesh, desc=desc)[0]


def run_seeds(configs, workdirs, *, init_states, step_fn: Callable, data_iters, num_steps: int,
              keys, mesh: Mesh, eval_hooks=None, desc: str = "train") -> list[LoopResult]:
  """`run` for S runs trained as one program (seeds of one configuration).

  `step_fn` is `jit_seeds_step(step, mesh)`; configs[i], workdirs[i],
  init_states[i], data_iters[i] and eval_hooks[i] are seed i's, and each
  workdir gets exactly what `run` would write there alone (checkpoints,
  metrics, config). Each seed resumes from its own newest checkpoint: a seed
  behind the others steps alone (the others masked) until they are level. A
  seed whose loss becomes NaN/inf stops (its last good checkpoint kept) while
  the others go on; TrainingDiverged then names it after they finish.
  """
  hooks = eval_hooks or [None] * len(configs)
  lanes = [_Lane(*lane) for lane in zip(configs, workdirs, data_iters, hooks)]
  return _run_lanes(lanes, init_states, step_fn=step_fn,
                    prepare_batch=lambda batches: shard_seed_batches(batches, mesh, keys),
                    stack=lambda states: stack_states(states, mesh),
                    unstack=lambda state: unstack_state(state, len(lanes)),
                    num_steps=num_steps, mesh=mesh, desc=desc)


def _start_lanes(lanes, init_states, mesh: Mesh) -> list:
  """Restores (or initialises) every lane; returns their states."""
  is_lead = jax.process_index() == 0
  states = []
  for lane, init_state in zip(lanes, init_states):
    lane.manager = checkpointing.make_manager(lane.workdir, lane.config)
    state, lane.start_step = restore_or_init(lane.manager, init_state, lane.data_iter, mesh,
                                             lane.config)
    lane.last_saved = lane.start_step
    states.append(state)
    if is_lead:  # After the restore, which refuses a workdir of another config.
      metrics_writer.write_config(lane.workdir, lane.config)
    lane.writer = metrics_writer.MetricsWriter(lane.workdir, enabled=is_lead,
                                               resume_step=lane.start_step)
  return states


def _log(lanes, stepping, state, unstack, done: int, window, compile_s: float, progress) -> None:
  """Checks and logs the window ending at step `done` for every lane that stepped."""
  window_s, window_steps = time.perf_counter() - window[0], window[1]
  states = unstack(state) if any(lane.eval_hook for lane in lanes) else None
  for i, lane in enumerate(lanes):
    host = _check(lane, i, done) if lane in stepping else None
    if host is None:
      continue
    record = _log_record(lane, host, done, window_s, window_steps, compile_s, len(stepping))
    with timing.phase("train curves"):
      _run_eval_hook(lane, done, states and states[i], record)
    lane.writer.write(done, record)
    progress.set_postfix(loss=f"{record['loss']:.3f}",
                         pairs_s=f"{record.get('pairs_per_s', 0):.0f}")


def _save(lanes, stepping, state, unstack, done: int) -> None:
  """Checkpoints every lane that stepped and saw no NaN (never a state that did)."""
  with timing.phase("checkpoint"):
    states = unstack(state)
    for i, lane in enumerate(lanes):
      if lane in stepping and lane.failure is None and _check(lane, i, done) is not None:
        checkpointing.save(lane.manager, done, states[i], lane.data_iter, lane.config)
        lane.last_saved = done


def _run_lanes(lanes: list[_Lane], init_states, *, step_fn, prepare_batch, stack, unstack,
               num_steps: int, mesh: Mesh, desc: str) -> list[LoopResult]:
  """The loop of `run` and `run_seeds`: step(state, batch, active) over the lanes."""
  with timing.phase("train init/restore"):
    state = stack(_start_lanes(lanes, init_states, mesh))
  for lane in lanes:
    if lane.start_step < num_steps and jax.process_index() == 0:
      run_record.write(lane.workdir)  # The code that trains its steps (docs/results.md).
    if lane.start_step and jax.process_index() == 0:
      print(f"{desc}: {lane.workdir} has finished its {num_steps} steps; nothing to train"
            if lane.start_step >= num_steps else
            f"{desc}: resuming {lane.workdir} from step {lane.start_step} of {num_steps}",
            file=sys.stderr, flush=True)
  config = lanes[0].config  # The lanes differ in their seed only.
  log_every = max(1, config.train.log_every_steps)
  ckpt_every = max(1, config.train.checkpoint_every_steps)
  first = min(lane.start_step for lane in lanes)
  progress = tqdm(total=num_steps, initial=first, desc=desc,
                  disable=jax.process_index() != 0, dynamic_ncols=True)
  window, compile_s = [time.perf_counter(), 0], 0.0  # [start, steps] of the log window.
  with _stop_on_signals() as requested:
    try:
      state, stopped_at = _steps(lanes, state, step_fn, prepare_batch, unstack, first,
                                 num_steps, log_every, ckpt_every, progress, window, compile_s,
                                 requested)
    finally:
      progress.close()
      for lane in lanes:
        lane.manager.wait_until_finished()
        lane.writer.close()
  if stopped_at is not None:
    step, signum = stopped_at
    name = signal.Signals(signum).name
    raise TrainingInterrupted(
        f"stopped by {name} at step {step} of {num_steps}; checkpoint saved in "
        f"{checkpointing.checkpoint_dir(lanes[0].workdir)}"
        + (f" (and {len(lanes) - 1} more runs)" if len(lanes) > 1 else "")
        + ". Rerun the same command to resume.", signum)
  failed = [f"{lane.workdir}: {lane.failure}" if len(lanes) > 1 else lane.failure
            for lane in lanes if lane.failure]
  if failed:
    raise TrainingDiverged(" | ".join(failed))
  return [LoopResult(state=s, start_step=lane.start_step, last_metrics=lane.writer.last)
          for lane, s in zip(lanes, unstack(state))]


def _steps(lanes, state, step_fn, prepare_batch, unstack, first, num_steps, log_every,
           ckpt_every, progress, window, compile_s, requested):
  """The steps of `_run_lanes`: returns (final state, None), or (state, (step, signal))
  when a signal asked to stop, after checkpointing that step."""
  for step in range(first, num_steps):
    active = [lane.failure is None and step >= lane.start_step for lane in lanes]
    if not any(active):
      break
    with timing.phase("train compile" if step == first else "train steps"):
      batches = [next(lane.data_iter) if a else None for lane, a in zip(lanes, active)]
      state, metrics = step_fn(state, prepare_batch(batches), np.asarray(active))
      if step == first:  # Keep compilation out of the throughput figure.
        jax.block_until_ready(metrics)
        compile_s = time.perf_counter() - window[0]
        window = [time.perf_counter(), -1]
    stepping = [lane for lane, a in zip(lanes, active) if a]
    for lane in stepping:
      lane.pending.append(metrics)
    window[1] += 1
    done = step + 1
    if done % log_every == 0 or done == num_steps or requested:
      with timing.phase("train steps"):  # The wait for the window's steps.
        _log(lanes, stepping, state, unstack, done, window, compile_s, progress)
      # After the eval hooks, so their time is not counted as training.
      window = [time.perf_counter(), 0]
    if done % ckpt_every == 0 or done == num_steps or requested:
      _save(lanes, stepping, state, unstack, done)
    progress.update(1)
    if requested and done < num_steps:
      return state, (done, requested[0])
  return state, None
