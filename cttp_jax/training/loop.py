"""The training loop every trainer shares (CTTP, seeds trained together, the T3 baseline).

    mesh = sharding.make_mesh()
    step_fn = sharding.jit_step(step, mesh)            # (state, batch) -> (state, metrics)
    result = loop.run(config, workdir, init_state=init, step_fn=step_fn,
                      data_iter=iter(grain_dataset), num_steps=steps,
                      prepare_batch=lambda b: sharding.shard_batch(b, mesh, keys), mesh=mesh)

`run` restores the newest orbax checkpoint of `workdir` (train state, grain
iterator state, config; a different config is refused) or initialises, then
steps, logs every `config.train.log_every_steps` (JSONL + TensorBoard, plus
what an optional `eval_hook(step, state)` returns) and checkpoints every
`config.train.checkpoint_every_steps`. A step must report metrics['loss'] and
metrics['nonfinite']; the step keeps its old state when nonfinite
(cttp_jax/training/nan_guard.py), and `run` then stops with TrainingDiverged
without saving, so the last good checkpoint stays. With a deterministic step, a
killed run resumes exactly.

The rhythm of a loop (steps, when to log and to checkpoint, the compile kept out
of the throughput, SIGINT / SIGTERM, the progress bar) is `step_rhythm`'s alone:
`run` and seeds trained together (cttp_jax/training/seeds.py's `run_seeds`)
both step to it, and share this module's restore, log-record and message helpers.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import sys
import threading
import time
from typing import Any, Callable, Iterator, Mapping

import jax
import ml_collections
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
from tqdm import tqdm

from cttp_jax import timing
from cttp_jax.rundir import checkpointing
from cttp_jax.rundir import config_io
from cttp_jax.rundir import metrics_writer
from cttp_jax.rundir import run_record
from cttp_jax.training import nan_guard

EvalHook = Callable[[int, Any], "Mapping[str, float] | None"]


class TrainingInterrupted(RuntimeError):
  """SIGINT or SIGTERM stopped training at a step boundary, after a checkpoint."""

  def __init__(self, message: str, signum: int):
    super().__init__(message)
    self.exit_code = 128 + signum  # What the shell reports for a process the signal ended.


@contextlib.contextmanager
def stop_on_signals():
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


# ---- the loop ----

@dataclasses.dataclass
class LoopResult:
  """What a loop ends with: the final state, the step it started from, the last record."""
  state: Any
  start_step: int
  last_metrics: dict[str, float]  # The last logged record ({} if nothing was logged).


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


def open_run(config: ml_collections.ConfigDict, workdir: str, init_state: Callable[[], Any],
             data_iter, mesh: Mesh):
  """(checkpoint manager, metrics writer, state, start step) of a run, restored or new;
  its config.json is written after the restore, which refuses a workdir of another config."""
  lead = jax.process_index() == 0
  manager = checkpointing.make_manager(workdir, config)
  state, start = restore_or_init(manager, init_state, data_iter, mesh, config)
  if lead:
    config_io.write_config(workdir, config)
  writer = metrics_writer.MetricsWriter(workdir, enabled=lead, resume_step=start)
  return manager, writer, state, start


def announce(desc: str, workdir: str, start: int, num_steps: int) -> None:
  """Records the code that trains a run's steps (docs/results.md); says when it resumes."""
  if jax.process_index() != 0:
    return
  if start < num_steps:
    run_record.write(workdir)
  if start:
    steps = f"{num_steps} step{'s' * (num_steps != 1)}"
    print(f"{desc}: {workdir} has finished its {steps}; nothing to train"
          if start >= num_steps else f"{desc}: resuming {workdir} from step {start} of {num_steps}",
          file=sys.stderr, flush=True)


def fetch(pending: list) -> list[dict[str, float]]:
  """The device metrics of some steps on the host, as floats (one sync)."""
  return [{k: float(v) for k, v in m.items()} for m in jax.device_get(pending)]


def interrupted(signum: int, step: int, num_steps: int, workdir: str, others: int = 0
                ) -> TrainingInterrupted:
  """TrainingInterrupted for signal `signum` at `step`: where its checkpoint is, how to resume."""
  return TrainingInterrupted(
      f"stopped by {signal.Signals(signum).name} at step {step} of {num_steps}; checkpoint "
      f"saved in {checkpointing.checkpoint_dir(workdir)}"
      + (f" (and {others} more runs)" if others else "") + ". Rerun the same command to resume.",
      signum)


def log_record(host: list[dict[str, float]], done: int, window_s: float, window_steps: int,
               compile_s: float, batch_size: int, sharing: int = 1) -> dict[str, float]:
  """The logged record of a window of steps: the last step's metrics, the window's mean
  loss, and its seconds. Seeds trained together share those seconds: each one's
  train_s is its share (window / `sharing`), and pairs_per_s its pairs over that
  share, so sums over runs mean what they mean for runs trained alone."""
  train_s = window_s / sharing
  # train_s: this window's training seconds, beside eval_s (the eval hook's), so
  # the curves' share of a run's time can be read back from metrics.jsonl.
  record = dict(host[-1], step=done, compile_s=compile_s, train_s=train_s)
  if window_steps:
    record["pairs_per_s"] = window_steps * batch_size / max(train_s, 1e-9)
  record["loss"] = float(np.mean([m["loss"] for m in host]))
  return record


def run_eval_hook(eval_hook: EvalHook | None, done: int, state, record: dict) -> None:
  """Adds what eval_hook(done, state) returns to `record`, with its seconds as eval_s."""
  with timing.phase("train curves"):
    eval_start = time.perf_counter()
    extra = eval_hook(done, state) if eval_hook is not None else None
    if extra:
      record["eval_s"] = time.perf_counter() - eval_start
      clash = sorted(set(extra) & set(record))
      if clash:
        raise ValueError(f"eval_hook returned metric names the training step uses: {clash}")
      record.update({k: float(v) for k, v in extra.items()})


# ---- the rhythm every loop steps to ----

@dataclasses.dataclass
class Window:
  """The steps since the last log: when the window began, how many steps it holds, and
  the seconds the run's first step took to compile (kept out of every window)."""
  start: float
  steps: int = 0
  compile_s: float = 0.0

  def seconds(self) -> float:
    """Seconds since the window began."""
    return time.perf_counter() - self.start


def step_rhythm(config: ml_collections.ConfigDict, *, first: int, num_steps: int,
                step: Callable[[int], Any], log: Callable[[int, Window], dict | None],
                save: Callable[[int], None], workdir: str, others: int = 0,
                desc: str = "train") -> None:
  """Steps `first` .. num_steps - 1 to the rhythm every loop shares (`run`, seeds.run_seeds).

  `step(i)` runs step i and returns its device metrics (None: nothing is left to
  train; the loop ends). The first step is waited for, so its compile is kept
  out of the log window. After every config.train.log_every_steps steps, the
  last and a signal's, `log(done, window)` checks and logs the window's steps
  and returns the record shown beside the progress bar (None: none); after every
  config.train.checkpoint_every_steps (the same three cases), `save(done)`.
  SIGINT / SIGTERM (stop_on_signals) end the loop at the next step boundary,
  logged and saved, with TrainingInterrupted naming `workdir` (and `others` runs).
  """
  log_every = max(1, config.train.log_every_steps)
  ckpt_every = max(1, config.train.checkpoint_every_steps)
  progress = tqdm(total=num_steps, initial=first, desc=desc,
                  disable=jax.process_index() != 0, dynamic_ncols=True)
  window = Window(time.perf_counter())
  try:
    with stop_on_signals() as requested:
      for i in range(first, num_steps):
        with timing.phase("train compile" if i == first else "train steps"):
          metrics = step(i)
          if metrics is not None and i == first:  # Keep compilation out of the throughput figure.
            jax.block_until_ready(metrics)
            window.compile_s = window.seconds()
            window.start, window.steps = time.perf_counter(), -1
        if metrics is None:
          break
        window.steps += 1
        done = i + 1
        if done % log_every == 0 or done == num_steps or requested:
          with timing.phase("train steps"):  # The wait for the window's steps.
            record = log(done, window)
            if record:
              progress.set_postfix(loss=f"{record['loss']:.3f}",
                                   pairs_s=f"{record.get('pairs_per_s', 0):.0f}")
          # After the eval hooks, so their time is not counted as training.
          window.start, window.steps = time.perf_counter(), 0
        if done % ckpt_every == 0 or done == num_steps or requested:
          with timing.phase("checkpoint"):
            save(done)
        progress.update(1)
        if requested and done < num_steps:
          raise interrupted(requested[0], done, num_steps, workdir, others)
  finally:
    progress.close()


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
  with timing.phase("train init/restore"):
    manager, writer, state, start = open_run(config, workdir, init_state, data_iter, mesh)
  announce(desc, workdir, start, num_steps)
  pending, last_saved = [], start  # Device metrics of the steps not yet checked.

  def checked(done: int) -> list[dict[str, float]]:
    # The pending steps' metrics on the host (one sync), after the NaN guard's check.
    nonlocal pending
    host, pending = fetch(pending), []
    if bad := nan_guard.first_nonfinite(host):
      raise nan_guard.TrainingDiverged(nan_guard.diverged(bad, done, last_saved, workdir))
    return host

  def step(_):
    nonlocal state
    state, metrics = step_fn(state, prepare_batch(next(data_iter)))
    pending.append(metrics)
    return metrics

  def log(done: int, window: Window) -> dict[str, float]:
    host = checked(done)
    record = log_record(host, done, window.seconds(), window.steps, window.compile_s,
                        config.train.global_batch_size)
    run_eval_hook(eval_hook, done, state, record)
    writer.write(done, record)
    return record

  def save(done: int) -> None:
    nonlocal last_saved
    checked(done)  # Never a state that saw a NaN.
    checkpointing.save(manager, done, state, data_iter, config)
    last_saved = done

  try:
    step_rhythm(config, first=start, num_steps=num_steps, step=step, log=log, save=save,
                workdir=workdir, desc=desc)
  finally:
    manager.wait_until_finished()
    writer.close()
  return LoopResult(state=state, start_step=start, last_metrics=writer.last)
