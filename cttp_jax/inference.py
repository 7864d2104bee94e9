"""Loading a trained run's encoder and embedding arrays with it.

    encoder = inference.load_run("runs/demo")
    h, z = encoder.embed(images, "bubble")      # preprocessed NHWC float32

Used by evaluation and notebooks. The run's own config (saved in its
checkpoint) rebuilds the model, so no config file is needed.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from cttp_jax import checkpointing
from cttp_jax import train as train_lib
from cttp_jax.models import cttp as cttp_lib


@dataclasses.dataclass(frozen=True)
class TrainedEncoder:
  model: cttp_lib.CTTPModel
  variables: Any
  config: ml_collections.ConfigDict
  step: int
  workdir: str

  @property
  def image_size(self) -> int:
    return int(self.config.data.image_size)

  def identity(self) -> dict[str, Any]:
    """Names this encoder exactly: its training config and checkpoint step."""
    from cttp_jax import metrics_writer  # pylint: disable=g-import-not-at-top
    config = metrics_writer.config_to_dict(self.config)
    for key in checkpointing.EVAL_KEYS:  # Evaluation settings do not change the features.
      config.pop(key, None)
    return {"name": "cttp", "workdir": os.path.abspath(self.workdir), "step": self.step,
            "config": config}

  def embed(self, images: np.ndarray, sensor: str, batch_size: int = 128
            ) -> tuple[np.ndarray, np.ndarray]:
    """(h, z) float32 numpy for preprocessed images [N, S, S, 3], in eval mode."""
    return batched_embed(functools.partial(_embed, self.model), self.variables, images, sensor,
                         batch_size)


# One compiled function per model and shape, shared by every encoder of that
# model (e.g. one built from the train state at each evaluation during training).
@functools.partial(jax.jit, static_argnums=(0, 3))
def _embed(model: cttp_lib.CTTPModel, variables, x, sensor: str):
  sensor_vars = cttp_lib.sensor_variables(model, variables["params"], variables["batch_stats"],
                                          sensor)
  return model.apply(sensor_vars, x, sensor, method=cttp_lib.CTTPModel.embed)


def from_state(model: cttp_lib.CTTPModel, state: Any, config: ml_collections.ConfigDict,
               workdir: str = "") -> TrainedEncoder:
  """The encoder of a train state (anything with step, params, batch_stats)."""
  return TrainedEncoder(model=model, variables={"params": state.params,
                                                "batch_stats": state.batch_stats},
                        config=config, step=int(state.step), workdir=workdir)


def batched_embed(fn, variables, images: np.ndarray, sensor: str, batch_size: int
                  ) -> tuple[np.ndarray, np.ndarray]:
  """Runs fn(variables, x, sensor) -> (h, z) over [N, S, S, 3] images in batches.

  Batches are padded to `batch_size`, so one compiled function serves all.
  """
  if images.ndim != 4 or images.shape[-1] != 3:
    raise ValueError(f"embed expects [N, S, S, 3] images, got shape {images.shape}")
  hs, zs = [], []
  for start in range(0, len(images), batch_size):
    chunk = images[start:start + batch_size]
    pad = batch_size - len(chunk)
    if pad:
      chunk = np.concatenate([chunk, np.repeat(chunk[-1:], pad, axis=0)])
    h, z = fn(variables, jnp.asarray(chunk, jnp.float32), sensor)
    hs.append(np.asarray(h[:batch_size - pad], np.float32))
    zs.append(np.asarray(z[:batch_size - pad], np.float32))
  return np.concatenate(hs), np.concatenate(zs)


def load_run(workdir: str, step: int | None = None) -> TrainedEncoder:
  """The encoder of run `workdir` at `step` (default: its latest checkpoint)."""
  config_path = os.path.join(workdir, "config.json")
  if not os.path.exists(config_path):
    raise FileNotFoundError(f"{workdir}: not a training run (no config.json)")
  with open(config_path) as f:
    config = ml_collections.ConfigDict(json.load(f))
  model = train_lib.create_model(config)
  tx = train_lib.make_optimizer(config, total_steps=1)  # Only its state's structure matters.
  abstract = jax.eval_shape(lambda: train_lib.init_state(model, tx, config))
  state, saved_config, step = checkpointing.restore_state(workdir, abstract, step)
  config = ml_collections.ConfigDict(saved_config)
  variables = {"params": state.params, "batch_stats": state.batch_stats}
  return TrainedEncoder(model=model, variables=variables, config=config, step=int(step),
                        workdir=workdir)
