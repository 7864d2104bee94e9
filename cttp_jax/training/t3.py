"""T3 baseline pretraining (MAE, tool classification or pose) on the shared loop.

    config = load_config(config_path("t3") + ":size=demo,mode=mae")
    config.data.dir = DATA
    t3.train(config, "runs/t3_mae")       # or cttp-t3-train
    params, config = t3.load_backbone("runs/t3_mae")

Everything CTTP's `cttp.train` does (orbax checkpoints of state + grain
iterator + config, exact resume, the NaN guard, metrics, eval hook) comes
from `cttp_jax/training/loop.py`, the optimiser from `state.make_optimizer`
and the batches from the same grain pipeline. The pose standardisation
statistics (train split, ddof 0) live in the train state, so a resumed run
uses exactly the values it started with.
"""

from __future__ import annotations

import functools
import os
from typing import Any, Callable, Mapping

import flax
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax

from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import pipeline
from cttp_jax.models import t3_pretrainer as pretrainer_lib
from cttp_jax.rundir import checkpointing
from cttp_jax.rundir import config_io
from cttp_jax.rundir import workdir_lock
from cttp_jax.training import config_checks
from cttp_jax.training import loop
from cttp_jax.training import nan_guard
from cttp_jax.training import sharding as sharding_lib
from cttp_jax.training import state as state_lib


@flax.struct.dataclass
class T3TrainState:
  step: jax.Array
  params: Any  # {'backbone': T3Model params, <the mode's head>}
  opt_state: Any
  rng: jax.Array  # Raw key data (config.rng_impl), so it checkpoints like any array.
  pose_mean: jax.Array  # [3]; 0 unless mode='pose'.
  pose_std: jax.Array  # [3]; 1 unless mode='pose'.


def split_pose_statistics(ds: dataset_lib.PairedDataset, config: ml_collections.ConfigDict):
  """(mean, std) of the train split's poses for mode='pose'; (0, 1) otherwise."""
  if config.pretraining.mode != "pose":
    return np.zeros(3), np.ones(3)
  split = pipeline.preprocessed_split(ds, config.data.train_split, config.data.image_size,
                                      config.data.cache)
  return pretrainer_lib.pose_statistics(np.stack([split[i]["pose"] for i in range(len(split))]))


def state_initializer(pretrainer: pretrainer_lib.T3Pretrainer, tx: optax.GradientTransformation,
                      config: ml_collections.ConfigDict, pose_stats) -> Callable[[], T3TrainState]:
  """init() -> the initial T3TrainState from config.seed (same values on every host).

  init is compiled without backend optimisation: it runs once, and on CPU
  that halves its compile. jax.eval_shape(init) gives the shapes for free.
  """
  size = config.data.image_size
  dummy = {s: jnp.zeros((2, size, size, 3), jnp.float32) for s in pretrainer.backbone.sensors}
  mean, std = (np.asarray(v, np.float32) for v in pose_stats)

  @functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})
  def init():
    init_key, step_key = jax.random.split(jax.random.key(config.seed, impl=config.rng_impl))
    params = pretrainer.init({"params": init_key, "masking": init_key}, dummy)["params"]
    return T3TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=tx.init(params),
                        rng=jax.random.key_data(step_key), pose_mean=jnp.asarray(mean),
                        pose_std=jnp.asarray(std))

  return init


def train_step(state: T3TrainState, batch: Mapping[str, jax.Array], rng: jax.Array, *,
               pretrainer: pretrainer_lib.T3Pretrainer, tx: optax.GradientTransformation
               ) -> tuple[T3TrainState, dict[str, jax.Array]]:
  """One update of the mode's loss; a non-finite loss or gradient keeps the old
  state and sets metrics['nonfinite']. rng draws the MAE masks."""
  def loss_fn(params):
    return pretrainer_lib.pretrain_loss(pretrainer, params, batch, rng,
                                        (state.pose_mean, state.pose_std))

  (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
  updates, opt_state = tx.update(grads, state.opt_state, state.params)
  grad_norm = optax.global_norm(grads)
  new_state = state.replace(step=state.step + 1, opt_state=opt_state,
                            params=optax.apply_updates(state.params, updates))
  new_state, nonfinite = nan_guard.keep_if_finite(new_state, state, loss, grad_norm)
  return new_state, dict(metrics, grad_norm=grad_norm, nonfinite=nonfinite)


def compile_step(pretrainer, tx, config: ml_collections.ConfigDict, mesh):
  """jit(train_step), sharded as CTTP's; the step's rng is folded from the state."""
  def step(state, batch):
    key = jax.random.wrap_key_data(state.rng, impl=config.rng_impl)
    return train_step(state, batch, jax.random.fold_in(key, state.step),
                      pretrainer=pretrainer, tx=tx)

  return sharding_lib.jit_step(step, mesh)


def check_config(config: ml_collections.ConfigDict) -> None:
  """Validates a T3 config whole, before any data is read; errors name the key."""
  config_checks.check_training_config(config)
  if config.pretraining.mode not in pretrainer_lib.MODES:
    raise ValueError(f"config.pretraining.mode must be one of {pretrainer_lib.MODES}, "
                     f"got {config.pretraining.mode!r}")
  config_checks.check_positive(config, ("train.num_steps", "pretraining.num_classes"))
  if not 0 <= config.pretraining.mask_ratio < 1:
    raise ValueError("config.pretraining.mask_ratio must be in [0, 1), got "
                     f"{config.pretraining.mask_ratio}")


def _check_dataset(config: ml_collections.ConfigDict, ds: dataset_lib.PairedDataset) -> None:
  config_checks.check_batch_fits(config, ds)
  if len(ds.tool_names) != config.pretraining.num_classes:
    raise ValueError(f"{ds.directory} has {len(ds.tool_names)} tools but "
                     f"config.pretraining.num_classes is {config.pretraining.num_classes}; "
                     f"set --config.pretraining.num_classes={len(ds.tool_names)}")


def train(config: ml_collections.ConfigDict, workdir: str,
          eval_hook: loop.EvalHook | None = None) -> dict[str, Any]:
  """Pretrains (or resumes, or skips a finished) T3 run in `workdir`; returns a summary.

  `eval_hook(step, state)` runs at every logged step; its dict is logged too.
  Checks and the workdir lock as CTTP's `train.train`.
  """
  check_config(config)
  ds = dataset_lib.open_dataset(config.data.dir)
  _check_dataset(config, ds)
  with workdir_lock.hold(workdir, enabled=jax.process_index() == 0):
    return _train_locked(config, ds, workdir, eval_hook)


def _train_locked(config, ds, workdir, eval_hook) -> dict[str, Any]:
  mesh = sharding_lib.make_mesh()
  sharding_lib.check_batch_divides(config.train.global_batch_size, mesh)
  pretrainer = pretrainer_lib.make_pretrainer(config)
  keys = pretrainer_lib.batch_keys(pretrainer)
  steps = config.train.num_steps
  tx = state_lib.make_optimizer(config, steps)
  # The pipeline first (it reads the split): a damaged shard leaves nothing in `workdir`.
  data_iter = iter(pipeline.train_dataset(ds, config.data.train_split,
                                          config_checks.input_config(config)))
  os.makedirs(workdir, exist_ok=True)
  pose_stats = split_pose_statistics(ds, config)
  result = loop.run(
      config, workdir, init_state=state_initializer(pretrainer, tx, config, pose_stats),
      step_fn=compile_step(pretrainer, tx, config, mesh), data_iter=data_iter, num_steps=steps,
      prepare_batch=lambda batch: sharding_lib.shard_batch(batch, mesh, keys), mesh=mesh,
      eval_hook=eval_hook, desc=f"t3-train ({config.pretraining.mode})")
  return {"steps": steps, "start_step": result.start_step,
          "final_loss": result.last_metrics.get("loss"), "workdir": workdir,
          "state": result.state}


def load_backbone(workdir: str, step: int | None = None) -> tuple[Any, ml_collections.ConfigDict, int]:
  """(T3Model params, the run's config, step) from run `workdir`'s checkpoint
  (default: the latest)."""
  config = config_io.read_config(workdir)
  pretrainer = pretrainer_lib.make_pretrainer(config)
  tx = state_lib.make_optimizer(config, total_steps=1)  # Only its state's structure matters.
  abstract = jax.eval_shape(state_initializer(pretrainer, tx, config, (np.zeros(3), np.ones(3))))
  state, saved_config, step = checkpointing.restore_state(workdir, abstract, step)
  return state.params["backbone"], ml_collections.ConfigDict(saved_config), int(step)
