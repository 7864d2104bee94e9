"""A CTTP run's model, optimiser and train state, built from its config.

Shared by every user of a CTTP model: training (cttp_jax/training/cttp.py), inference
(cttp_jax/inference.py), the T3 baseline (its optimiser) and the evaluation
encoders. Nothing here reads data or writes files.
"""

from __future__ import annotations

import json
from typing import Any

import flax
import jax
import jax.numpy as jnp
import ml_collections
import optax

from cttp_jax.models import cttp as cttp_lib
from cttp_jax.rundir import config_io


@flax.struct.dataclass
class TrainState:
  step: jax.Array
  params: Any
  batch_stats: Any
  opt_state: Any
  rng: jax.Array  # Raw uint32 key data, so it checkpoints like any array.


def compute_dtype(name: str):
  try:
    return {"float32": jnp.float32, "bfloat16": jnp.bfloat16}[name]
  except KeyError:
    raise ValueError(f"config.model.dtype must be 'float32' or 'bfloat16', got {name!r}") from None


def create_model(config: ml_collections.ConfigDict) -> cttp_lib.CTTPModel:
  m = config.model
  encoder = dict(m.encoder)
  encoder["dtype"] = compute_dtype(m.get("dtype", "float32"))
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
  key = json.dumps([config_io.config_to_dict(config[k]) for k in ("model", "loss", "optim")]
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
