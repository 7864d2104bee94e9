"""CTTP pretraining: `train` runs (or resumes) one run in a work directory.

The pieces are each in their own module of cttp_jax/training/: the model,
optimiser and state (state.py), the pure step (step.py), compiled by sharding.py
and guarded by nan_guard.py, the config's checks and step count
(config_checks.py), the learning-curve evals (learning_curves.py). Resumption,
logging and the log / checkpoint rhythm are loop.py's, shared with the T3
baseline and with seeds trained together (seeds.py); what the run leaves on
disk is cttp_jax/rundir/'s.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import ml_collections
from jax.sharding import Mesh

from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import pipeline
from cttp_jax.data import preprocess as preprocess_lib
from cttp_jax.rundir import io_util
from cttp_jax.rundir import metrics_writer
from cttp_jax.rundir import workdir_lock
from cttp_jax.training import config_checks
from cttp_jax.training import gradcache
from cttp_jax.training import learning_curves
from cttp_jax.training import loop
from cttp_jax.training import sharding as sharding_lib
from cttp_jax.training import state as state_lib
from cttp_jax.training import step as step_lib


def train(config: ml_collections.ConfigDict, workdir: str,
          eval_hook: loop.EvalHook | None = None) -> dict[str, Any]:
  """Trains (or resumes) a CTTP run in `workdir`; returns a summary dict.

  Resumption is exact: the checkpoint holds the train state (params, batch
  statistics, optimiser state, step, RNG), the grain iterator state and the
  config, and the step is deterministic. `eval_hook(step, state)` runs at
  every logged step and its dict is logged with the training metrics. The
  config is checked whole first, then the dataset's shards; the run then
  holds `workdir`'s lock (cttp_jax/rundir/workdir_lock.py), so a second run on it
  fails at once.
  """
  config_checks.check_config(config)
  ds = dataset_lib.open_dataset(config.data.dir)
  with workdir_lock.hold(workdir, enabled=jax.process_index() == 0):
    return _train_locked(config, ds, workdir, eval_hook)


def run_parts(config: ml_collections.ConfigDict, ds: dataset_lib.PairedDataset, mesh: Mesh):
  """(steps, model, optimiser, step function (make_step), batch keys) of a CTTP run,
  after the checks that need the dataset and the mesh."""
  config_checks.check_batch_fits(config, ds)
  steps = config_checks.total_steps(config, ds.num_examples(config.data.train_split))
  sharding_lib.check_batch_divides(config.train.global_batch_size, mesh)
  options = config_checks.step_options(config)
  gradcache.check_chunk_size(options["chunk_size"], config.train.global_batch_size,
                             mesh.devices.size)
  absent = [s for s in config.model.sensors if s not in ds.sensor_names]
  if absent:
    raise ValueError(f"config.model.sensors has {absent}, which the dataset {ds.directory} "
                     f"does not hold; it has {ds.sensor_names} (its metadata)")
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, steps)
  supervised = config_checks.supervised_sensors(config, ds)
  keys = config_checks.batch_keys(config, model.sensors, supervised)
  step = step_lib.make_step(model, tx, config.loss.name, supervised, **options)
  return steps, model, tx, step, keys


def start_run(config: ml_collections.ConfigDict, ds: dataset_lib.PairedDataset,
              workdir: str, keys: tuple[str, ...] = ()) -> Any:
  """The run's data iterator, whose batches hold the fields `keys` only (the step's; empty:
  all); then `workdir` with its preprocessing record. The pipeline comes first: it reads
  (and with the cache, preprocesses) the split and checks the sampler can fill its
  batches, so a damaged shard or an impossible batch leaves nothing in `workdir`."""
  inputs = config_checks.input_config(config, keys)
  data_iter = iter(pipeline.train_dataset(ds, config.data.train_split, inputs))
  os.makedirs(workdir, exist_ok=True)
  if jax.process_index() == 0:  # What raw frames need to be embedded (cttp_jax/inference.py).
    io_util.write_json_atomic(os.path.join(workdir, preprocess_lib.RUN_FILE),
                              pipeline.describe_preprocessing(ds, config.data.image_size))
  return data_iter


def run_summary(config: ml_collections.ConfigDict, workdir: str, steps: int,
                result: loop.LoopResult) -> dict[str, Any]:
  """What `train` returns, with the learning curves' plot when the run has them."""
  summary = {"steps": steps, "start_step": result.start_step,
             "final_loss": result.last_metrics.get("loss"), "workdir": workdir,
             "state": result.state}
  if jax.process_index() == 0:  # The loss (and any curves) beside the run, as a PNG.
    from cttp_jax.evaluation import plots  # pylint: disable=g-import-not-at-top
    summary["learning_curves"] = plots.learning_curves(
        metrics_writer.read_metrics(workdir), os.path.join(workdir, "learning_curves.png"))
  return summary


def _train_locked(config, ds, workdir, eval_hook) -> dict[str, Any]:
  mesh = sharding_lib.make_mesh()
  steps, model, tx, step, keys = run_parts(config, ds, mesh)
  if eval_hook is None and learning_curves.enabled(config):
    eval_hook = learning_curves.periodic_evals(config, ds, model, steps)
  data_iter = start_run(config, ds, workdir, keys)
  result = loop.run(
      config, workdir, init_state=lambda: state_lib.init_state(model, tx, config),
      step_fn=step_lib.cached_step(config, step, mesh, sharding_lib.jit_step),
      data_iter=data_iter,
      num_steps=steps, prepare_batch=lambda batch: sharding_lib.shard_batch(batch, mesh, keys),
      mesh=mesh, eval_hook=eval_hook, desc="cttp-train")
  return run_summary(config, workdir, steps, result)
