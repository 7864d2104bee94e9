"""CTTP pretraining: train state, a pure sharded step, and the training loop.

The step is one pure function (state, batch, rng) -> (state, metrics). It is
jit-compiled with the state replicated and the batch sharded over a `data`
mesh axis; under jit the contrastive loss and BatchNorm see the *global*
batch, so negatives come from every device and every host.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from typing import Any, Iterator, Mapping

import flax
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
from tqdm import tqdm

from cttp_jax import checkpointing
from cttp_jax import losses
from cttp_jax import metrics_writer
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import pipeline
from cttp_jax.models import cttp as cttp_lib

DATA_AXIS = "data"


class TrainingDiverged(RuntimeError):
  """The loss or the gradients became NaN/inf; the last good checkpoint is kept."""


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
      bn_running=m.get("bn_running", "shared"))  # Runs from before the option were shared.


def make_optimizer(config: ml_collections.ConfigDict, total_steps: int) -> optax.GradientTransformation:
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
  if o.weight_decay:
    return optax.adamw(lr, weight_decay=o.weight_decay)
  return optax.adam(lr)


def init_state(model: cttp_lib.CTTPModel, tx: optax.GradientTransformation,
               config: ml_collections.ConfigDict) -> TrainState:
  """Initialises parameters from config.seed (same values on every host)."""
  size = config.data.image_size
  dummy = {s: jnp.zeros((2, size, size, 3), jnp.float32) for s in model.sensors}
  init_key = jax.random.key(config.seed, impl=config.model.init_rng_impl)

  @jax.jit
  def _init():
    variables = model.init(init_key, dummy, train=False)
    params = variables["params"]
    return TrainState(step=jnp.zeros((), jnp.int32), params=params,
                      batch_stats=cttp_lib.init_batch_stats(model, variables.get("batch_stats", {})),
                      opt_state=tx.init(params),
                      rng=jax.random.key_data(jax.random.key(config.seed + 1)))

  return _init()


def train_step(state: TrainState, batch: Mapping[str, jax.Array], rng: jax.Array, *,
               model: cttp_lib.CTTPModel, tx: optax.GradientTransformation,
               loss_name: str) -> tuple[TrainState, dict[str, jax.Array]]:
  """One contrastive update. Pure: the same inputs give the same outputs.

  A non-finite loss or gradient leaves the state unchanged and sets
  metrics['nonfinite'], so no NaN ever reaches parameters or checkpoints.
  """
  inputs = {s: batch[s] for s in model.sensors}

  del rng  # Nothing in the model is stochastic; kept for augmentation or dropout.

  def loss_fn(params):
    out, batch_stats = cttp_lib.apply_model(model, params, state.batch_stats, inputs, train=True)
    z = cttp_lib.stack_embeddings(out["z"], model.sensors)
    loss = losses.contrastive_loss(loss_name, z, out["temperature"])
    return loss, (batch_stats, z, out["temperature"])

  (loss, (batch_stats, z, temperature)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
      state.params)
  updates, opt_state = tx.update(grads, state.opt_state, state.params)
  params = optax.apply_updates(state.params, updates)
  grad_norm = optax.global_norm(grads)
  finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
  new_state = state.replace(step=state.step + 1, params=params, batch_stats=batch_stats,
                            opt_state=opt_state)
  # Keep the old state (step included) when anything is non-finite.
  new_state = jax.tree.map(lambda new, old: jnp.where(finite, new, old), new_state, state)
  sims = losses.similarity_stats(jax.lax.stop_gradient(z))
  metrics = {"loss": loss, "temperature": temperature, "grad_norm": grad_norm,
             "positive_cosine": sims["positive_cosine"],
             "negative_cosine": sims["negative_cosine"],
             "nonfinite": jnp.logical_not(finite)}
  return new_state, metrics


def make_mesh(devices=None) -> Mesh:
  devices = jax.devices() if devices is None else devices
  return Mesh(np.asarray(devices), (DATA_AXIS,))


def check_batch_divides(global_batch_size: int, mesh: Mesh) -> None:
  n = mesh.devices.size
  if global_batch_size % n:
    raise ValueError(f"global batch size {global_batch_size} is not divisible by the "
                     f"{n} devices of the mesh; choose a multiple of {n}")


def compile_step(model, tx, loss_name: str, mesh: Mesh):
  """jit(train_step) with the state replicated, the batch sharded, state donated.

  The rng for each step is folded from the state's key and step inside the
  compiled function, so the host never touches it.
  """
  replicated = NamedSharding(mesh, P())
  batch_sharding = NamedSharding(mesh, P(DATA_AXIS))

  def step(state, batch):
    rng = jax.random.fold_in(jax.random.wrap_key_data(state.rng), state.step)
    return train_step(state, batch, rng, model=model, tx=tx, loss_name=loss_name)

  return jax.jit(step, in_shardings=(replicated, batch_sharding),
                 out_shardings=(replicated, replicated), donate_argnums=0)


def shard_batch(batch: Mapping[str, np.ndarray], mesh: Mesh, keys) -> dict[str, jax.Array]:
  """This process's slice of the global batch -> global arrays sharded on `data`."""
  sharding = NamedSharding(mesh, P(DATA_AXIS))
  return {k: jax.make_array_from_process_local_data(sharding, np.asarray(batch[k]))
          for k in keys}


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


def input_config(config: ml_collections.ConfigDict) -> pipeline.InputConfig:
  d = config.data
  return pipeline.InputConfig(image_size=d.image_size,
                              global_batch_size=config.train.global_batch_size,
                              seed=config.seed, augment=d.augment, cache=d.cache,
                              num_threads=d.num_threads, prefetch=d.prefetch)


def _fetch(metrics_list):
  """Device metrics of several steps -> list of host dicts (one sync)."""
  host = jax.device_get(metrics_list)
  return [{k: float(v) for k, v in m.items()} for m in host]


def train(config: ml_collections.ConfigDict, workdir: str) -> dict[str, Any]:
  """Trains (or resumes) a CTTP run in `workdir`; returns a summary dict.

  Resumption is exact: the checkpoint holds the train state (params, batch
  statistics, optimiser state, step, RNG), the grain iterator state and the
  config, and the step is deterministic.
  """
  if not config.data.dir:
    raise ValueError("config.data.dir is empty: pass --data-dir (a built dataset directory)")
  ds = dataset_lib.open_dataset(config.data.dir)
  num_train = ds.num_examples(config.data.train_split)
  steps = total_steps(config, num_train)
  mesh = make_mesh()
  check_batch_divides(config.train.global_batch_size, mesh)

  model = create_model(config)
  tx = make_optimizer(config, steps)
  os.makedirs(workdir, exist_ok=True)
  is_lead = jax.process_index() == 0

  data_iter = iter(pipeline.train_dataset(ds, config.data.train_split, input_config(config)))
  manager = checkpointing.make_manager(workdir, config)
  replicated = NamedSharding(mesh, P())
  abstract = jax.eval_shape(lambda: init_state(model, tx, config))
  abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=replicated),
                          abstract)
  state, start_step = checkpointing.restore_latest(manager, abstract, data_iter, config)
  if state is None:
    state = jax.device_put(init_state(model, tx, config), replicated)
    start_step = 0
  if is_lead:  # After the restore, which refuses a workdir of another config.
    metrics_writer.write_config(workdir, config)
  writer = metrics_writer.MetricsWriter(workdir, enabled=is_lead, resume_step=start_step)

  step_fn = compile_step(model, tx, config.loss.name, mesh)
  log_every = max(1, config.train.log_every_steps)
  ckpt_every = max(1, config.train.checkpoint_every_steps)
  pending, last_saved, compile_s = [], start_step, 0.0
  window_start, window_steps = time.perf_counter(), 0
  bs = config.train.global_batch_size
  progress = tqdm(total=steps, initial=start_step, desc="cttp-train", disable=not is_lead,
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
    for step in range(start_step, steps):
      batch = shard_batch(next(data_iter), mesh, model.sensors)
      state, metrics = step_fn(state, batch)
      pending.append(metrics)
      window_steps += 1
      done = step + 1
      if step == start_step:  # Keep compilation out of the throughput figure.
        jax.block_until_ready(metrics)
        compile_s = time.perf_counter() - window_start
        window_start, window_steps = time.perf_counter(), 0
      if done % log_every == 0 or done == steps:
        host = check(pending, done)
        pending = []
        elapsed = time.perf_counter() - window_start
        record = dict(host[-1], step=done, compile_s=compile_s)
        if window_steps:
          record["pairs_per_s"] = window_steps * bs / max(elapsed, 1e-9)
        record["loss"] = float(np.mean([m["loss"] for m in host]))
        writer.write(done, record)
        progress.set_postfix(loss=f"{record['loss']:.3f}",
                             pairs_s=f"{record.get('pairs_per_s', 0):.0f}")
        window_start, window_steps = time.perf_counter(), 0
      if done % ckpt_every == 0 or done == steps:
        check(pending, done)  # Never save a state that saw a NaN.
        checkpointing.save(manager, done, state, data_iter, config)
        last_saved = done
      progress.update(1)
  finally:
    progress.close()
    manager.wait_until_finished()
    writer.close()
  return {"steps": steps, "start_step": start_step, "final_loss": writer.last.get("loss"),
          "workdir": workdir, "state": state}
