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
"""

from __future__ import annotations

import dataclasses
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

DATA_AXIS = "data"

EvalHook = Callable[[int, Any], "Mapping[str, float] | None"]


class TrainingDiverged(RuntimeError):
  """The loss or the gradients became NaN/inf; the last good checkpoint is kept."""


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


# ---- the loop ----

@dataclasses.dataclass
class LoopResult:
  state: Any
  start_step: int
  last_metrics: dict[str, float]  # The last logged record ({} if nothing was logged).


def _fetch(metrics_list):
  """Device metrics of several steps -> list of host dicts (one sync)."""
  host = jax.device_get(metrics_list)
  return [{k: float(v) for k, v in m.items()} for m in host]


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


class _Logger:
  """Windowed metrics: averages the loss, times throughput, runs the eval hook."""

  def __init__(self, writer, batch_size: int, eval_hook: EvalHook | None):
    self.writer, self.batch_size, self.eval_hook = writer, batch_size, eval_hook
    self.compile_s = 0.0
    self.restart()

  def restart(self):
    self.window_start, self.window_steps = time.perf_counter(), 0

  def log(self, done: int, host: list[dict[str, float]], state) -> dict[str, float]:
    elapsed = time.perf_counter() - self.window_start
    # train_s: this window's training seconds, beside eval_s (the eval hook's), so
    # the curves' share of a run's time can be read back from metrics.jsonl.
    record = dict(host[-1], step=done, compile_s=self.compile_s, train_s=elapsed)
    if self.window_steps:
      record["pairs_per_s"] = self.window_steps * self.batch_size / max(elapsed, 1e-9)
    record["loss"] = float(np.mean([m["loss"] for m in host]))
    eval_start = time.perf_counter()
    extra = self.eval_hook(done, state) if self.eval_hook is not None else None
    if extra:
      record["eval_s"] = time.perf_counter() - eval_start
      clash = sorted(set(extra) & set(record))
      if clash:
        raise ValueError(f"eval_hook returned metric names the training step uses: {clash}")
      record.update({k: float(v) for k, v in extra.items()})
    self.writer.write(done, record)
    self.restart()  # After the eval hook, so its time is not counted as training.
    return record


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
  is_lead = jax.process_index() == 0
  manager = checkpointing.make_manager(workdir, config)
  state, start_step = restore_or_init(manager, init_state, data_iter, mesh, config)
  if is_lead:  # After the restore, which refuses a workdir of another config.
    metrics_writer.write_config(workdir, config)
  writer = metrics_writer.MetricsWriter(workdir, enabled=is_lead, resume_step=start_step)
  logger = _Logger(writer, config.train.global_batch_size, eval_hook)
  log_every = max(1, config.train.log_every_steps)
  ckpt_every = max(1, config.train.checkpoint_every_steps)
  pending, last_saved = [], start_step
  progress = tqdm(total=num_steps, initial=start_step, desc=desc, disable=not is_lead,
                  dynamic_ncols=True)

  def check(pending_metrics, upto_step):
    host = _fetch(pending_metrics)
    bad = [m for m in host if m["nonfinite"]]
    if bad:
      raise TrainingDiverged(
          f"loss or gradients became NaN/inf (loss={bad[0]['loss']}) before step {upto_step}; "
          f"training stopped. The last good checkpoint (step {last_saved}) is kept in "
          f"{checkpointing.checkpoint_dir(workdir)}.")
    return host

  try:
    for step in range(start_step, num_steps):
      state, metrics = step_fn(state, prepare_batch(next(data_iter)))
      pending.append(metrics)
      logger.window_steps += 1
      done = step + 1
      if step == start_step:  # Keep compilation out of the throughput figure.
        jax.block_until_ready(metrics)
        logger.compile_s = time.perf_counter() - logger.window_start
        logger.restart()
      if done % log_every == 0 or done == num_steps:
        record = logger.log(done, check(pending, done), state)
        pending = []
        progress.set_postfix(loss=f"{record['loss']:.3f}",
                             pairs_s=f"{record.get('pairs_per_s', 0):.0f}")
      if done % ckpt_every == 0 or done == num_steps:
        check(pending, done)  # Never save a state that saw a NaN.
        checkpointing.save(manager, done, state, data_iter, config)
        last_saved = done
      progress.update(1)
  finally:
    progress.close()
    manager.wait_until_finished()
    writer.close()
  return LoopResult(state=state, start_step=start_step, last_metrics=writer.last)
