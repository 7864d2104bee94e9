"""Seeds trained together: S runs of one configuration as one compiled program.

    summaries = train_seeds.train_seeds([config_42, config_43, config_44],
                                        ["runs/bs64_seed42", "runs/bs64_seed43", ...])

The configs may differ in `seed` only. The train states are stacked on a
leading seed axis and one jitted `jax.vmap` of the CTTP step updates them all
(training_loop.jit_seeds_step); each seed is initialised from its own seed
and reads its own input stream, the batches it would read trained alone, so
each seed's parameters equal (to float rounding) those of its lone run
(tests/test_train_seeds.py). A shared stream would save host work but change
every seed but one's run, so it is not offered.

Every workdir ends up exactly as `train.train` leaves it (checkpoints/,
metrics.jsonl, config.json, tensorboard/, the preprocessing record), so
evaluation, `cttp-eval` and resumption by either path are unchanged; a seed
behind the others on resume steps alone until they are level, and a seed
whose loss becomes NaN/inf stops alone. Logged train_s is each seed's share
of the window's seconds (docs/training.md).
"""

from __future__ import annotations

import contextlib
from typing import Any, Sequence

import jax
import ml_collections

from cttp_jax import checkpointing
from cttp_jax import metrics_writer
from cttp_jax import train
from cttp_jax import train_config
from cttp_jax import train_state
from cttp_jax import train_step
from cttp_jax import training_loop
from cttp_jax import workdir_lock
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.evaluation import periodic


def check_same_but_seed(configs: Sequence[ml_collections.ConfigDict]) -> None:
  """Raises ValueError unless the configs differ in their `seed` only, and all do."""
  if not configs:
    raise ValueError("train_seeds needs at least one config")
  seeds = [c.seed for c in configs]
  if len(set(seeds)) != len(seeds):
    raise ValueError(f"train_seeds: the configs' seeds must differ, got {seeds}")
  first = metrics_writer.config_to_dict(configs[0])
  for config in configs[1:]:
    other = metrics_writer.config_to_dict(config)
    differences = checkpointing.diff_keys({k: v for k, v in first.items() if k != "seed"},
                                          {k: v for k, v in other.items() if k != "seed"})
    if differences:
      raise ValueError(f"train_seeds: config of seed {config.seed} differs from seed "
                       f"{configs[0].seed}'s beyond the seed: " + "; ".join(differences))


def train_seeds(configs: Sequence[ml_collections.ConfigDict],
                workdirs: Sequence[str]) -> list[dict[str, Any]]:
  """Trains (or resumes, or skips finished) runs configs[i] in workdirs[i] together;
  returns `train.train`'s summary of each. One config is a plain `train.train`."""
  if len(configs) != len(workdirs):
    raise ValueError(f"train_seeds: {len(configs)} configs but {len(workdirs)} workdirs")
  if len(set(workdirs)) != len(workdirs):
    raise ValueError(f"train_seeds: the workdirs must differ, got {list(workdirs)}")
  if len(configs) == 1:
    return [train.train(configs[0], workdirs[0])]
  check_same_but_seed(configs)
  for config in configs:
    train_config.check_config(config)
  ds = dataset_lib.open_dataset(configs[0].data.dir)
  with contextlib.ExitStack() as locks:
    for workdir in workdirs:
      locks.enter_context(workdir_lock.hold(workdir, enabled=jax.process_index() == 0))
    return _train_locked(list(configs), ds, list(workdirs))


def _train_locked(configs, ds, workdirs) -> list[dict[str, Any]]:
  mesh = training_loop.make_mesh()
  steps, model, tx, step, keys = train.run_parts(configs[0], ds, mesh)
  hooks = [periodic.periodic_evals(c, ds, model, steps) if train.has_train_evals(c) else None
           for c in configs]
  data_iters = [train.start_run(c, ds, w) for c, w in zip(configs, workdirs)]
  step_fn = train_step.cached_step(configs[0], step, mesh, training_loop.jit_seeds_step)
  results = training_loop.run_seeds(
      configs, workdirs, init_states=[lambda c=c: train_state.init_state(model, tx, c) for c in configs],
      step_fn=step_fn, data_iters=data_iters, num_steps=steps, keys=keys, mesh=mesh,
      eval_hooks=hooks, desc=f"cttp-train x{len(configs)} seeds")
  return [train.run_summary(c, w, steps, r) for c, w, r in zip(configs, workdirs, results)]
