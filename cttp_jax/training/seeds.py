"""Seeds trained together: S runs of one configuration as one compiled program.

    summaries = seeds.train_seeds([config_42, config_43, config_44],
                                  ["runs/bs64_seed42", "runs/bs64_seed43", ...])

The configs may differ in `seed` only. The train states are stacked on a
leading seed axis and one jitted `jax.vmap` of the CTTP step updates them all
(`jit_seeds_step`); each seed is initialised from its own seed
and reads its own input stream, the batches it would read trained alone, so
each seed's parameters equal (to float rounding) those of its lone run
(tests/cttp_jax/training/test_seeds_slow.py). A shared stream would save host work but change
every seed but one's run, so it is not offered.

Every workdir ends up exactly as `cttp.train` leaves it (checkpoints/,
metrics.jsonl, config.json, tensorboard/, the preprocessing record), so
evaluation, `cttp-eval` and resumption by either path are unchanged; a seed
behind the others on resume steps alone until they are level, and a seed
whose loss becomes NaN/inf stops alone. Logged train_s is each seed's share
of the window's seconds (docs/training.md). The loop steps to the plain loop's
rhythm (loop.step_rhythm: log, checkpoint, signals, progress bar).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from typing import Any, Callable, Iterator, Sequence

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from cttp_jax import timing
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.rundir import checkpointing
from cttp_jax.rundir import config_io
from cttp_jax.rundir import workdir_lock
from cttp_jax.training import config_checks
from cttp_jax.training import cttp
from cttp_jax.training import learning_curves
from cttp_jax.training import loop
from cttp_jax.training import nan_guard
from cttp_jax.training import sharding as sharding_lib
from cttp_jax.training import state as state_lib
from cttp_jax.training import step as step_lib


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
  batches = NamedSharding(mesh, P(None, sharding_lib.DATA_AXIS))
  return jax.jit(jax.vmap(masked), in_shardings=(replicated, batches, replicated),
                 out_shardings=(replicated, replicated), donate_argnums=0)


def shard_seed_batches(batches, mesh: Mesh, keys) -> dict[str, jax.Array]:
  """S host batches (None for a seed not stepping: any other's stands in) ->
  global [S, B, ...] arrays sharded on the example axis."""
  like = next(b for b in batches if b is not None)
  sharding = NamedSharding(mesh, P(None, sharding_lib.DATA_AXIS))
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

# ---- the loop of seeds trained together ----

@dataclasses.dataclass(eq=False)  # Lanes are compared by identity.
class _Lane:
  """One seed's run: its own workdir, config, data iterator, checkpoints, log and eval hook."""
  config: ml_collections.ConfigDict
  workdir: str
  data_iter: Iterator
  eval_hook: loop.EvalHook | None
  manager: Any = None
  writer: Any = None
  start_step: int = 0
  last_saved: int = 0
  failure: str | None = None  # Why it stopped (its loss became NaN/inf).
  pending: list = dataclasses.field(default_factory=list)  # Its unchecked step metrics.


def _check(lane: _Lane, index: int, upto_step: int):
  """Lane's pending metrics on the host (its row of the seed axis), emptied; marks the
  lane failed (and returns None) if one of its steps saw a NaN/inf."""
  host = [{k: float(v[index]) for k, v in m.items()} for m in jax.device_get(lane.pending)]
  lane.pending = []
  bad = nan_guard.first_nonfinite(host)
  if bad:
    lane.failure = nan_guard.diverged(bad, upto_step, lane.last_saved, lane.workdir)
    return None
  return host


def _log(lanes, stepping, states, done: int, window: loop.Window) -> dict | None:
  """Checks and logs the window ending at step `done` for every lane that stepped;
  returns the last record logged (None: none)."""
  window_s, record = window.seconds(), None
  for i, lane in enumerate(lanes):
    host = _check(lane, i, done) if lane in stepping else None
    if host is None:
      continue
    record = loop.log_record(host, done, window_s, window.steps, window.compile_s,
                             lane.config.train.global_batch_size, len(stepping))
    loop.run_eval_hook(lane.eval_hook, done, states and states[i], record)
    lane.writer.write(done, record)
  return record


def _save(lanes, stepping, states, done: int) -> None:
  """Checkpoints every lane that stepped and saw no NaN (never a state that did)."""
  for i, lane in enumerate(lanes):
    if lane in stepping and lane.failure is None and _check(lane, i, done) is not None:
      checkpointing.save(lane.manager, done, states[i], lane.data_iter, lane.config)
      lane.last_saved = done


def run_seeds(configs, workdirs, *, init_states, step_fn, data_iters, num_steps: int,
              keys, mesh, eval_hooks=None, desc: str = "train") -> list[loop.LoopResult]:
  """loop.run for S runs trained as one program (seeds of one configuration), to the
  same rhythm (loop.step_rhythm); each seed keeps its own resume, checkpoints,
  metrics and stopping.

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
  with timing.phase("train init/restore"):
    states = []
    for lane, init_state in zip(lanes, init_states):
      lane.manager, lane.writer, state, lane.start_step = loop.open_run(
          lane.config, lane.workdir, init_state, lane.data_iter, mesh)
      lane.last_saved = lane.start_step
      states.append(state)
    state = stack_states(states, mesh)
  for lane in lanes:
    loop.announce(desc, lane.workdir, lane.start_step, num_steps)
  stepping: list[_Lane] = []  # The lanes the last step trained.

  def step(i):
    nonlocal state, stepping
    active = [lane.failure is None and i >= lane.start_step for lane in lanes]
    if not any(active):
      return None  # Every seed has stopped.
    batches = [next(lane.data_iter) if a else None for lane, a in zip(lanes, active)]
    state, metrics = step_fn(state, shard_seed_batches(batches, mesh, keys), np.asarray(active))
    stepping = [lane for lane, a in zip(lanes, active) if a]
    for lane in stepping:
      lane.pending.append(metrics)
    return metrics

  def log(done, window):
    states = unstack_state(state, len(lanes)) if any(l.eval_hook for l in lanes) else None
    return _log(lanes, stepping, states, done, window)

  def save(done):
    _save(lanes, stepping, unstack_state(state, len(lanes)), done)

  try:
    # The lanes differ in their seed only, so the first one's config gives the rhythm.
    loop.step_rhythm(lanes[0].config, first=min(lane.start_step for lane in lanes),
                     num_steps=num_steps, step=step, log=log, save=save,
                     workdir=lanes[0].workdir, others=len(lanes) - 1, desc=desc)
  finally:
    for lane in lanes:
      lane.manager.wait_until_finished()
      lane.writer.close()
  failed = [f"{lane.workdir}: {lane.failure}" for lane in lanes if lane.failure]
  if failed:
    raise nan_guard.TrainingDiverged(" | ".join(failed))
  return [loop.LoopResult(state=s, start_step=lane.start_step, last_metrics=lane.writer.last)
          for lane, s in zip(lanes, unstack_state(state, len(lanes)))]


# ---- training ----

def check_same_but_seed(configs: Sequence[ml_collections.ConfigDict]) -> None:
  """Raises ValueError unless the configs differ in their `seed` only, and all do."""
  if not configs:
    raise ValueError("train_seeds needs at least one config")
  seeds = [c.seed for c in configs]
  if len(set(seeds)) != len(seeds):
    raise ValueError(f"train_seeds: the configs' seeds must differ, got {seeds}")
  first = config_io.config_to_dict(configs[0])
  for config in configs[1:]:
    other = config_io.config_to_dict(config)
    differences = checkpointing.diff_keys({k: v for k, v in first.items() if k != "seed"},
                                          {k: v for k, v in other.items() if k != "seed"})
    if differences:
      raise ValueError(f"train_seeds: config of seed {config.seed} differs from seed "
                       f"{configs[0].seed}'s beyond the seed: " + "; ".join(differences))


def train_seeds(configs: Sequence[ml_collections.ConfigDict],
                workdirs: Sequence[str]) -> list[dict[str, Any]]:
  """Trains (or resumes, or skips finished) runs configs[i] in workdirs[i] together;
  returns `cttp.train`'s summary of each. One config is a plain `cttp.train`."""
  if len(configs) != len(workdirs):
    raise ValueError(f"train_seeds: {len(configs)} configs but {len(workdirs)} workdirs")
  if len(set(workdirs)) != len(workdirs):
    raise ValueError(f"train_seeds: the workdirs must differ, got {list(workdirs)}")
  if len(configs) == 1:
    return [cttp.train(configs[0], workdirs[0])]
  check_same_but_seed(configs)
  for config in configs:
    config_checks.check_config(config)
  ds = dataset_lib.open_dataset(configs[0].data.dir)
  with contextlib.ExitStack() as locks:
    for workdir in workdirs:
      locks.enter_context(workdir_lock.hold(workdir, enabled=jax.process_index() == 0))
    return _train_locked(list(configs), ds, list(workdirs))


def _train_locked(configs, ds, workdirs) -> list[dict[str, Any]]:
  mesh = sharding_lib.make_mesh()
  steps, model, tx, step, keys = cttp.run_parts(configs[0], ds, mesh)
  hooks = [learning_curves.periodic_evals(c, ds, model, steps) if learning_curves.enabled(c)
           else None for c in configs]
  data_iters = [cttp.start_run(c, ds, w, keys) for c, w in zip(configs, workdirs)]
  step_fn = step_lib.cached_step(configs[0], step, mesh, jit_seeds_step)
  results = run_seeds(
      configs, workdirs,
      init_states=[lambda c=c: state_lib.init_state(model, tx, c) for c in configs],
      step_fn=step_fn, data_iters=data_iters, num_steps=steps, keys=keys, mesh=mesh,
      eval_hooks=hooks, desc=f"cttp-train x{len(configs)} seeds")
  return [cttp.run_summary(c, w, steps, r) for c, w, r in zip(configs, workdirs, results)]
