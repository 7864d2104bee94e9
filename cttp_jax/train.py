"""CTTP pretraining: train state, a pure sharded step, and `train`.

The step is one pure function (state, batch, rng) -> (state, metrics). It is
jit-compiled with the state replicated and the batch sharded over a `data`
mesh axis; under jit the contrastive loss and BatchNorm see the *global*
batch, so negatives come from every device and every host. Checkpoints,
resumption, logging and the NaN guard are `cttp_jax/training_loop.py`'s,
shared with the T3 baseline; `make_optimizer` is every trainer's optimiser.
"""

from __future__ import annotations

import json
import os
from typing import Any, Mapping

import flax
import jax
import jax.numpy as jnp
import ml_collections
import optax
from jax.sharding import Mesh

from cttp_jax import gradcache
from cttp_jax import io_util
from cttp_jax import losses
from cttp_jax import metrics_writer
from cttp_jax import training_loop
from cttp_jax import workdir_lock
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import pipeline
from cttp_jax.data import preprocess as preprocess_lib
from cttp_jax.data import samplers
from cttp_jax.models import cttp as cttp_lib
from cttp_jax.models import resnet as resnet_lib
# The shared sharding helpers, under the names callers of this module use.
from cttp_jax.training_loop import (DATA_AXIS, TrainingDiverged, check_batch_divides,  # pylint: disable=unused-import
                                    make_mesh, shard_batch)


@flax.struct.dataclass
class TrainState:
  step: jax.Array
  params: Any
  batch_stats: Any
  opt_state: Any
  rng: jax.Array  # Raw uint32 key data, so it checkpoints like any array.


def _dtype(name: str):
  try:
    return {"float32": jnp.float32, "bfloat16": jnp.bfloat16}[name]
  except KeyError:
    raise ValueError(f"config.model.dtype must be 'float32' or 'bfloat16', got {name!r}") from None


def create_model(config: ml_collections.ConfigDict) -> cttp_lib.CTTPModel:
  m = config.model
  encoder = dict(m.encoder)
  encoder["dtype"] = _dtype(m.get("dtype", "float32"))
  return cttp_lib.CTTPModel(
      encoder=encoder, sensors=tuple(m.sensors), share_encoder=m.share_encoder,
      bn_mode=m.bn_mode, head_hidden_dim=m.head_hidden_dim, head_out_dim=m.head_out_dim,
      learnable_temperature=m.learnable_temperature, init_temperature=config.loss.temperature,
      learnable_bias=config.loss.name == "sigmoid", init_bias=config.loss.get("init_bias", -10.0),
      bn_running=m.get("bn_running", "shared"))  # Runs from before the option were shared.


def make_optimizer(config: ml_collections.ConfigDict, total_steps: int) -> optax.GradientTransformation:
  """Adam(W) from config.optim: learning_rate, weight_decay, schedule, warmup_steps.

  Optional fields (absent from CTTP configs, whose defaults they keep):
  b2 (Adam's second-moment decay, 0.999) and decay_kernels_only (False:
  weight decay on every parameter; True: on `kernel` leaves only, as MAE).
  """
  o = config.optim
  if o.learning_rate <= 0:
    raise ValueError(f"config.optim.learning_rate must be positive, got {o.learning_rate}")
  if o.schedule == "constant":
    lr = o.learning_rate if not o.warmup_steps else optax.join_schedules(
        [optax.linear_schedule(0.0, o.learning_rate, o.warmup_steps),
         optax.constant_schedule(o.learning_rate)], [o.warmup_steps])
  elif o.schedule == "cosine":
    lr = optax.warmup_cosine_decay_schedule(0.0, o.learning_rate, o.warmup_steps,
                                            max(total_steps, o.warmup_steps + 1))
  else:
    raise ValueError(f"config.optim.schedule must be 'constant' or 'cosine', got {o.schedule!r}")
  b2 = o.get("b2", 0.999)
  if o.weight_decay:
    mask = _kernels_only if o.get("decay_kernels_only", False) else None
    return optax.adamw(lr, b2=b2, weight_decay=o.weight_decay, mask=mask)
  return optax.adam(lr, b2=b2)


def _kernels_only(params):
  # Not biases (attention's are 2-D), norm scales, tokens or position embeddings.
  return jax.tree_util.tree_map_with_path(
      lambda path, _: getattr(path[-1], "key", None) == "kernel", params)


# Compiled initialisers by everything but the seed, which they take as an argument:
# the seeds and batch sizes of a sweep share one compile. An optax state's initial
# value depends on the optimiser's kind, not its learning rate or schedule, so the
# first run's `tx` stands for later ones of the same config.optim.
_INITS: dict[str, Any] = {}


def init_state(model: cttp_lib.CTTPModel, tx: optax.GradientTransformation,
               config: ml_collections.ConfigDict) -> TrainState:
  """Initialises parameters from config.seed (same values on every host)."""
  key = json.dumps([metrics_writer.config_to_dict(config[k]) for k in ("model", "loss", "optim")]
                   + [config.data.image_size], sort_keys=True)
  if key not in _INITS:
    size, impl = config.data.image_size, config.model.init_rng_impl

    @jax.jit
    def _init(seed):
      dummy = {s: jnp.zeros((2, size, size, 3), jnp.float32) for s in model.sensors}
      variables = model.init(jax.random.key(seed, impl=impl), dummy, train=False)
      params = variables["params"]
      return TrainState(step=jnp.zeros((), jnp.int32), params=params,
                        batch_stats=cttp_lib.init_batch_stats(model, variables.get("batch_stats", {})),
                        opt_state=tx.init(params),
                        rng=jax.random.key_data(jax.random.key(seed + 1)))

    _INITS[key] = _init
  return _INITS[key](jnp.uint32(config.seed))


def loss_and_grads(state: TrainState, batch: Mapping[str, jax.Array], rng: jax.Array, *,
                   model: cttp_lib.CTTPModel, loss_name: str,
                   supervised_sensors: tuple[str, ...] = (), num_negatives: int = 0,
                   chunk_size: int = 0, chunk_loop: str = "auto", pairs: str = "",
                   hard_negatives: tuple = ()):
  """((loss, temperature, z, new batch_stats), gradient w.r.t. the parameters) of a step.

  Contrastive, or with loss_name losses.SUPERVISED the head's outputs are tool
  logits against batch['tool'], on the sensors `supervised_sensors` only.
  num_negatives > 0 keeps that many random negatives per anchor (from `rng`);
  chunk_size > 0 runs the encoder in chunks of that many pairs (BatchNorm per
  chunk) with the full loss's exact gradient (cttp_jax/gradcache.py), the chunks
  in a while loop or unrolled (`chunk_loop`, gradcache.resolve_loop). `pairs`
  (config.loss.pairs, losses.pair_mask) restricts the sensor pairs aligned.
  `hard_negatives` ((name, value) pairs of losses.HARD_NEGATIVE_DEFAULTS) reweights
  NT-Xent's negatives or adds its IFM term.
  """
  inputs = {s: batch[s] for s in model.sensors}
  pair_mask = losses.pair_mask(model.sensors, pairs)

  def embed(params, batch_stats, inputs):
    out, batch_stats = cttp_lib.apply_model(model, params, batch_stats, inputs, train=True)
    return cttp_lib.stack_embeddings(out["z"], model.sensors), batch_stats

  def loss_of(params, z):
    temperature, bias = cttp_lib.loss_scalars(model, params)
    if loss_name == losses.SUPERVISED:
      weights = [float(s in supervised_sensors) for s in model.sensors]
      return losses.tool_cross_entropy(z, batch["tool"], weights), temperature
    return losses.contrastive_loss(loss_name, z, temperature, bias=bias,
                                   num_negatives=num_negatives, rng=rng,
                                   pairs=pair_mask, **dict(hard_negatives)), temperature

  if chunk_size:
    return gradcache.value_and_grad(embed, loss_of, state.params, state.batch_stats, inputs,
                                    chunk_size, chunk_loop)

  def full_loss(params):
    z, batch_stats = embed(params, state.batch_stats, inputs)
    loss, temperature = loss_of(params, z)
    return loss, (temperature, z, batch_stats)

  (loss, aux), grads = jax.value_and_grad(full_loss, has_aux=True)(state.params)
  return (loss, *aux), grads


def train_step(state: TrainState, batch: Mapping[str, jax.Array], rng: jax.Array, *,
               model: cttp_lib.CTTPModel, tx: optax.GradientTransformation,
               loss_name: str, supervised_sensors: tuple[str, ...] = (), **options
               ) -> tuple[TrainState, dict[str, jax.Array]]:
  """One update. Pure: the same inputs give the same outputs.

  The loss and its options (`options`: num_negatives, chunk_size) are
  `loss_and_grads`'. A non-finite loss or gradient leaves the state unchanged
  and sets metrics['nonfinite'], so no NaN ever reaches parameters or checkpoints.
  """
  (loss, temperature, z, batch_stats), grads = loss_and_grads(
      state, batch, rng, model=model, loss_name=loss_name,
      supervised_sensors=supervised_sensors, **options)
  updates, opt_state = tx.update(grads, state.opt_state, state.params)
  params = optax.apply_updates(state.params, updates)
  grad_norm = optax.global_norm(grads)
  new_state = state.replace(step=state.step + 1, params=params, batch_stats=batch_stats,
                            opt_state=opt_state)
  new_state, nonfinite = training_loop.keep_if_finite(new_state, state, loss, grad_norm)
  sims = losses.similarity_stats(jax.lax.stop_gradient(z))
  metrics = {"loss": loss, "temperature": temperature, "grad_norm": grad_norm,
             "positive_cosine": sims["positive_cosine"],
             "negative_cosine": sims["negative_cosine"],
             "nonfinite": nonfinite}
  return new_state, metrics


def make_step(model, tx, loss_name: str, supervised_sensors: tuple[str, ...] = (), **options):
  """train_step as (state, batch) -> (state, metrics), for jit_step or jit_seeds_step.

  `options`: train_step's num_negatives and chunk_size (step_options(config)).
  The rng for each step is folded from the state's key and step inside the
  compiled function, so the host never touches it.
  """
  def step(state, batch):
    rng = jax.random.fold_in(jax.random.wrap_key_data(state.rng), state.step)
    return train_step(state, batch, rng, model=model, tx=tx, loss_name=loss_name,
                      supervised_sensors=supervised_sensors, **options)

  return step


def compile_step(model, tx, loss_name: str, mesh: Mesh, supervised_sensors: tuple[str, ...] = (),
                 **options):
  """jit(make_step(...)) with the state replicated, the batch sharded, state donated."""
  return training_loop.jit_step(make_step(model, tx, loss_name, supervised_sensors, **options),
                                mesh)


# Compiled steps by everything but the seed (and the log and checkpoint rhythm, which
# the step never reads): the seeds of a sweep's batch size trained one after the
# other share one trace and compile. The newest few are kept.
_STEPS: dict[str, Any] = {}
_STEPS_KEPT = 4


def step_key(config: ml_collections.ConfigDict, mesh: Mesh) -> str:
  """What a run's compiled step depends on: its config but the seed, and the mesh."""
  c = metrics_writer.config_to_dict(config)
  c.pop("seed")
  return json.dumps([c, [d.id for d in mesh.devices.flat]], sort_keys=True)


def cached_step(config: ml_collections.ConfigDict, step, mesh: Mesh, compile_fn):
  """compile_fn(step, mesh) (training_loop.jit_step or jit_seeds_step), reused for
  any later run whose step_key and compile_fn are the same."""
  key = step_key(config, mesh) + compile_fn.__name__
  if key not in _STEPS:
    while len(_STEPS) >= _STEPS_KEPT:
      _STEPS.pop(next(iter(_STEPS)))
    _STEPS[key] = compile_fn(step, mesh)
  return _STEPS[key]


def hard_negative_options(config: ml_collections.ConfigDict) -> dict[str, float]:
  """The NT-Xent variants' settings (losses.multi_sensor_nt_xent); absent: the plain loss."""
  return {k: float(config.loss.get(k, default)) for k, default in losses.HARD_NEGATIVE_DEFAULTS.items()}


def step_options(config: ml_collections.ConfigDict) -> dict[str, Any]:
  """train_step's optional behaviours; fields absent from a config (all runs made
  before them) keep the plain step, so those runs still resume."""
  return {"num_negatives": config.loss.get("num_negatives", 0),
          "chunk_size": config.train.get("chunk_size", 0),
          "chunk_loop": config.train.get("chunk_loop", "auto"),
          "pairs": config.loss.get("pairs", ""),
          "hard_negatives": tuple(sorted(hard_negative_options(config).items()))}


def total_steps(config: ml_collections.ConfigDict, num_train_examples: int | None = None) -> int:
  """Optimiser steps of a run: the one place the project derives them.

  `num_train_examples` (the train split's size) is needed only when the length
  is in epochs; a length in examples (`train.num_examples`) fixes the steps alone.
  """
  t = config.train
  bs = t.global_batch_size
  if bs <= 0:
    raise ValueError(f"config.train.global_batch_size must be positive, got {bs}")
  if bool(t.num_epochs) == bool(t.num_examples):
    raise ValueError("Set exactly one of config.train.num_epochs and config.train.num_examples "
                     f"(got num_epochs={t.num_epochs}, num_examples={t.num_examples})")
  if t.num_epochs:
    if t.num_epochs < 0:
      raise ValueError(f"config.train.num_epochs must be positive, got {t.num_epochs}")
    if num_train_examples is None:
      raise ValueError("config.train.num_epochs is set: the number of steps needs the train "
                       "split's size (num_train_examples)")
    steps = t.num_epochs * pipeline.steps_per_epoch(num_train_examples, bs)
  else:
    if t.num_examples < 0:
      raise ValueError(f"config.train.num_examples must be positive, got {t.num_examples}")
    steps = t.num_examples // bs
  if steps <= 0:
    length = (f"{t.num_examples} examples" if t.num_examples else
              f"{t.num_epochs} epochs of {num_train_examples} train examples")
    raise ValueError(f"Training would run 0 steps ({length}, batch {bs}); lengthen it or "
                     "lower the batch size")
  return steps


def supervised_sensors(config: ml_collections.ConfigDict, ds: dataset_lib.PairedDataset
                       ) -> tuple[str, ...]:
  """The sensors whose tool labels train a supervised run (config.loss.sensors,
  default all); () for a contrastive run. Checks the head can hold every tool."""
  if config.loss.name != losses.SUPERVISED:
    return ()
  sensors = tuple(config.loss.get("sensors", None) or config.model.sensors)
  unknown = [s for s in sensors if s not in config.model.sensors]
  if unknown:
    raise ValueError(f"config.loss.sensors has {unknown}, not among config.model.sensors "
                     f"{tuple(config.model.sensors)}")
  if config.model.head_out_dim < len(ds.tool_names):
    raise ValueError(f"config.model.head_out_dim is {config.model.head_out_dim}: a supervised "
                     f"run needs one logit per tool ({len(ds.tool_names)} in {ds.directory})")
  return sensors


def input_config(config: ml_collections.ConfigDict) -> pipeline.InputConfig:
  d = config.data
  return pipeline.InputConfig(image_size=d.image_size,
                              global_batch_size=config.train.global_batch_size,
                              seed=config.seed, augment=d.augment, cache=d.cache,
                              cache_dtype=d.get("cache_dtype", "float32"),
                              num_threads=d.num_threads, prefetch=d.prefetch,
                              sampler=samplers.SamplerConfig.from_config(d.get("sampler")),
                              view_augment=tuple(sorted(preprocess_lib.check_view_augment(
                                  d.get("view_augment")).items())))


def periodic_evals(config: ml_collections.ConfigDict, ds: dataset_lib.PairedDataset,
                   model: cttp_lib.CTTPModel, num_steps: int) -> training_loop.EvalHook:
  """An eval hook running the evaluators config.train_evals.names (entries of
  config.evals) at every logged step (or at config.train_evals.num_points of them,
  evenly spaced over the `num_steps`), on the first config.train_evals.max_examples rows of each split
  they read (config.train_evals.split_map: read validation rows in place of the
  unseen-grasps test split), with the current state's encoder; their flat figures (registry.summarise)
  are logged as `eval/<figure>` beside the training metrics, for learning curves."""
  from cttp_jax import inference  # pylint: disable=g-import-not-at-top  (inference imports train)
  from cttp_jax.evaluation import registry  # pylint: disable=g-import-not-at-top
  evals = registry.select(config.evals, config.train_evals.names)
  registry.check(evals)  # Before training starts.

  points = config.train_evals.get("num_points", 0)
  every = config.train.log_every_steps

  def hook(step, state):
    # With num_points, only at the log steps that cross one of `points` evenly
    # spaced marks (and the last step), so the curves cost the same whatever the length.
    if points and step != num_steps and (step * points) // num_steps == (
        max(step - every, 0) * points) // num_steps:
      return {}
    encoder = inference.from_state(model, state, config)
    results = registry.run_evals(encoder, ds, evals, batch_size=config.eval_batch_size,
                                 max_examples=config.train_evals.max_examples,
                                 split_map=dict(config.train_evals.get("split_map", {})))
    return {f"eval/{k}": v for k, v in registry.summarise(results).items()}

  return hook


def check_positive(config: ml_collections.ConfigDict, keys) -> None:
  """Raises ValueError naming the first of `keys` (dotted) that is not a positive integer."""
  for key in keys:
    value = config
    for part in key.split("."):
      value = value[part]
    if isinstance(value, bool) or not isinstance(value, int):
      raise ValueError(f"config.{key} must be an integer, got {value!r}")
    if value <= 0:
      raise ValueError(f"config.{key} must be positive, got {value}")


def check_training_config(config: ml_collections.ConfigDict) -> None:
  """What every trainer's config needs, checked before any data is read or file written."""
  if not config.data.dir:
    raise ValueError("config.data.dir is empty: pass --data-dir (a built dataset directory)")
  check_positive(config, ("data.image_size", "data.num_threads", "data.prefetch",
                          "train.global_batch_size", "train.log_every_steps",
                          "train.checkpoint_every_steps", "train.keep_checkpoints"))
  if config.optim.warmup_steps < 0:
    raise ValueError(f"config.optim.warmup_steps must be >= 0, got {config.optim.warmup_steps}")
  make_optimizer(config, total_steps=1)  # Its own checks name the optim.* keys.
  if config.get("train_evals") and config.train_evals.names:
    from cttp_jax.evaluation import registry  # pylint: disable=g-import-not-at-top
    registry.check(registry.select(config.evals, config.train_evals.names))


def check_config(config: ml_collections.ConfigDict) -> None:
  """Validates a CTTP config whole; each error names its key (config.loss.temperature ...)."""
  check_training_config(config)
  loss, model = config.loss, config.model
  if loss.name not in losses.LOSSES + (losses.SUPERVISED,):
    raise ValueError(f"config.loss.name must be one of "
                     f"{', '.join(losses.LOSSES + (losses.SUPERVISED,))}, got {loss.name!r}")
  low, high = cttp_lib.CTTPModel.min_temperature, cttp_lib.CTTPModel.max_temperature
  if not isinstance(loss.temperature, (int, float)) or loss.temperature <= 0:
    raise ValueError(f"config.loss.temperature must be > 0, got {loss.temperature!r}")
  if not low <= loss.temperature <= high:
    raise ValueError(f"config.loss.temperature must be in [{low}, {high}] (the model's "
                     f"temperature bounds), got {loss.temperature}")
  if model.encoder.get("name") not in resnet_lib.ARCHITECTURES:
    raise ValueError(f"config.model.encoder.name must be one of "
                     f"{', '.join(resnet_lib.ARCHITECTURES)}, got {model.encoder.get('name')!r}")
  _dtype(model.get("dtype", "float32"))
  samplers.SamplerConfig.from_config(config.data.get("sampler"))  # Errors name the key.
  preprocess_lib.check_view_augment(config.data.get("view_augment"))
  losses.check_hard_negatives(loss.name, **hard_negative_options(config))
  options = step_options(config)
  if loss.name != losses.SUPERVISED:
    losses.check_num_negatives(loss.name, options["num_negatives"],
                               config.train.global_batch_size, len(model.sensors))
    if losses.pair_mask(tuple(model.sensors), options["pairs"]) is not None and \
        options["num_negatives"]:
      raise ValueError("config.loss.num_negatives and config.loss.pairs cannot be combined: "
                       "subsampled negatives are drawn over all sensors")
  elif options["pairs"]:
    raise ValueError(f"config.loss.pairs is {options['pairs']!r}, but the supervised loss "
                     "has no sensor pairs; leave it ''")
  gradcache.check_chunk_size(options["chunk_size"], config.train.global_batch_size)
  gradcache.resolve_loop(options["chunk_loop"])
  for key, allowed in (("bn_mode", cttp_lib.BN_MODES), ("bn_running", cttp_lib.BN_RUNNING)):
    if model.get(key, allowed[0]) not in allowed:
      raise ValueError(f"config.model.{key} must be one of {', '.join(allowed)}, "
                       f"got {model[key]!r}")
  if config.train.num_examples:
    total_steps(config)
  else:  # Its length needs the split's size; check it as if the split were one batch.
    total_steps(config, config.train.global_batch_size)


def train(config: ml_collections.ConfigDict, workdir: str,
          eval_hook: training_loop.EvalHook | None = None) -> dict[str, Any]:
  """Trains (or resumes) a CTTP run in `workdir`; returns a summary dict.

  Resumption is exact: the checkpoint holds the train state (params, batch
  statistics, optimiser state, step, RNG), the grain iterator state and the
  config, and the step is deterministic. `eval_hook(step, state)` runs at
  every logged step and its dict is logged with the training metrics. The
  config is checked whole first, then the dataset's shards; the run then
  holds `workdir`'s lock (cttp_jax/workdir_lock.py), so a second run on it
  fails at once.
  """
  check_config(config)
  ds = dataset_lib.open_dataset(config.data.dir)
  with workdir_lock.hold(workdir, enabled=jax.process_index() == 0):
    return _train_locked(config, ds, workdir, eval_hook)


def run_parts(config: ml_collections.ConfigDict, ds: dataset_lib.PairedDataset, mesh: Mesh):
  """(steps, model, optimiser, step function (make_step), batch keys) of a CTTP run,
  after the checks that need the dataset and the mesh."""
  steps = total_steps(config, ds.num_examples(config.data.train_split))
  check_batch_divides(config.train.global_batch_size, mesh)
  options = step_options(config)
  gradcache.check_chunk_size(options["chunk_size"], config.train.global_batch_size,
                             mesh.devices.size)
  absent = [s for s in config.model.sensors if s not in ds.sensor_names]
  if absent:
    raise ValueError(f"config.model.sensors has {absent}, which the dataset {ds.directory} "
                     f"does not hold; it has {ds.sensor_names} (its metadata)")
  model = create_model(config)
  tx = make_optimizer(config, steps)
  supervised = supervised_sensors(config, ds)
  keys = model.sensors + (("tool",) if supervised else ())
  return steps, model, tx, make_step(model, tx, config.loss.name, supervised, **options), keys


def start_run(config: ml_collections.ConfigDict, ds: dataset_lib.PairedDataset,
              workdir: str) -> Any:
  """Creates `workdir` with its preprocessing record; returns the run's data iterator."""
  os.makedirs(workdir, exist_ok=True)
  if jax.process_index() == 0:  # What raw frames need to be embedded (cttp_jax/inference.py).
    io_util.write_json_atomic(os.path.join(workdir, preprocess_lib.RUN_FILE),
                              pipeline.describe_preprocessing(ds, config.data.image_size))
  return iter(pipeline.train_dataset(ds, config.data.train_split, input_config(config)))


def has_train_evals(config: ml_collections.ConfigDict) -> bool:
  return bool(config.get("train_evals") and config.train_evals.names)


def run_summary(config: ml_collections.ConfigDict, workdir: str, steps: int,
                result: training_loop.LoopResult) -> dict[str, Any]:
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
  mesh = make_mesh()
  steps, model, tx, step, keys = run_parts(config, ds, mesh)
  if eval_hook is None and has_train_evals(config):
    eval_hook = periodic_evals(config, ds, model, steps)
  data_iter = start_run(config, ds, workdir)
  result = training_loop.run(
      config, workdir, init_state=lambda: init_state(model, tx, config),
      step_fn=cached_step(config, step, mesh, training_loop.jit_step), data_iter=data_iter,
      num_steps=steps, prepare_batch=lambda batch: shard_batch(batch, mesh, keys),
      mesh=mesh, eval_hook=eval_hook, desc="cttp-train")
  return run_summary(config, workdir, steps, result)
