"""CTTP's training step: one pure function (state, batch, rng) -> (state, metrics).

It is jit-compiled with the state replicated and the batch sharded over a `data`
mesh axis (cttp_jax/training/sharding.py); under jit the contrastive loss and
BatchNorm see the *global* batch, so negatives come from every device and host.
Compiled steps are cached across the runs of a sweep that differ only by seed.
"""

from __future__ import annotations

import json
from typing import Any, Mapping

import jax
import ml_collections
import optax
from jax.sharding import Mesh

from cttp_jax import losses
from cttp_jax.models import cttp as cttp_lib
from cttp_jax.rundir import config_io
from cttp_jax.training import gradcache
from cttp_jax.training import nan_guard
from cttp_jax.training import sharding as sharding_lib
from cttp_jax.training.state import TrainState


def loss_and_grads(state: TrainState, batch: Mapping[str, jax.Array], rng: jax.Array, *,
                   model: cttp_lib.CTTPModel, loss_name: str,
                   supervised_sensors: tuple[str, ...] = (), num_negatives: int = 0,
                   chunk_size: int = 0, chunk_loop: str = "auto", pairs: str = "",
                   hard_negatives: tuple = (), negative_block: int = 0):
  """((loss, temperature, z, new batch_stats), gradient w.r.t. the parameters) of a step.

  Contrastive, or with loss_name losses.SUPERVISED the head's outputs are tool
  logits against batch['tool'], on the sensors `supervised_sensors` only.
  num_negatives > 0 keeps that many random negatives per anchor (from `rng`), and
  negative_block > 0 those of the anchor's block of that many pairs (losses.py);
  chunk_size > 0 runs the encoder in chunks of that many pairs (BatchNorm per
  chunk) with the full loss's exact gradient (cttp_jax/training/gradcache.py), the chunks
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
                                   negative_block=negative_block, pairs=pair_mask,
                                   pose=batch.get("pose"), finger=batch.get("finger"),
                                   **dict(hard_negatives)), temperature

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
  new_state, nonfinite = nan_guard.keep_if_finite(new_state, state, loss, grad_norm)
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
  return sharding_lib.jit_step(make_step(model, tx, loss_name, supervised_sensors, **options),
                                mesh)


# Compiled steps by everything but the seed (and the log and checkpoint rhythm, which
# the step never reads): the seeds of a sweep's batch size trained one after the
# other share one trace and compile. The newest few are kept.
_STEPS: dict[str, Any] = {}


_STEPS_KEPT = 4


def step_key(config: ml_collections.ConfigDict, mesh: Mesh) -> str:
  """What a run's compiled step depends on: its config but the seed, and the mesh."""
  c = config_io.config_to_dict(config)
  c.pop("seed")
  return json.dumps([c, [d.id for d in mesh.devices.flat]], sort_keys=True)


def cached_step(config: ml_collections.ConfigDict, step, mesh: Mesh, compile_fn):
  """compile_fn(step, mesh) (sharding.jit_step or seeds.jit_seeds_step), reused for
  any later run whose step_key and compile_fn are the same."""
  key = step_key(config, mesh) + compile_fn.__name__
  if key not in _STEPS:
    while len(_STEPS) >= _STEPS_KEPT:
      _STEPS.pop(next(iter(_STEPS)))
    _STEPS[key] = compile_fn(step, mesh)
  return _STEPS[key]
