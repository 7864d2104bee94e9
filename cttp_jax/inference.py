"""Loading a trained run's encoder and embedding arrays with it.

    encoder = inference.load_run("runs/demo")
    h, z = encoder.embed(images, "bubble")      # preprocessed NHWC float32

Used by evaluation and notebooks. The run's own config (saved in its
checkpoint) rebuilds the model, so no config file is needed.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from cttp_jax import checkpointing
from cttp_jax import metrics_writer
from cttp_jax import train as train_lib
from cttp_jax.models import cttp as cttp_lib


@dataclasses.dataclass(frozen=True)
class BatchNormNet:
  """An encoder's network as its BatchNorm running statistics see it.

  forward(variables, x, sensor, train=False) -> (h, z), where variables holds
  'params' and ONE set of 'batch_stats' (train=True: BatchNorm normalises with
  batch statistics and the running ones are left as they are). It is
  hashable (a frozen dataclass), so jitted functions take it as a static
  argument. sensor_stats maps each
  sensor to the set it is embedded with now; mode names how those sets came
  about: 'per_sensor' (one per sensor, kept in training), 'shared' (one for
  all), or a mode set by evaluation.bn_stats.with_bn_stats.
  """
  forward: Callable
  params: Any
  sensor_stats: Mapping[str, Any]
  mode: str


@dataclasses.dataclass(frozen=True)
class CTTPForward:
  """CTTPModel.embed with one set of running statistics."""
  model: cttp_lib.CTTPModel

  def __call__(self, variables, x, sensor: str, train: bool = False):
    out = self.model.apply(variables, x, sensor, train, method=cttp_lib.CTTPModel.embed,
                           mutable=["batch_stats"] if train else False)
    return out[0] if train else out


@functools.partial(jax.jit, static_argnums=(0, 3))
def embed_with_sensor_stats(forward, variables, x, sensor: str):
  """forward with variables = {"params", "batch_stats": {sensor: set}}."""
  return forward({"params": variables["params"], "batch_stats": variables["batch_stats"][sensor]},
                 x, sensor)


@dataclasses.dataclass(frozen=True)
class TrainedEncoder:
  """A run's model and variables. bn_stats is None for the statistics the run
  kept (variables as checkpointed); evaluation.bn_stats.with_bn_stats sets it,
  and variables['batch_stats'] then holds one set per sensor."""
  model: cttp_lib.CTTPModel
  variables: Any
  config: ml_collections.ConfigDict
  step: int
  workdir: str
  bn_stats: str | None = None
  bn_stats_detail: Mapping[str, Any] | None = None  # How they were made, for identity().

  @property
  def image_size(self) -> int:
    return int(self.config.data.image_size)

  def identity(self) -> dict[str, Any]:
    """Names this encoder exactly: its training config and checkpoint step
    (and the BatchNorm statistics mode, when one was chosen)."""
    config = metrics_writer.config_to_dict(self.config)
    for key in checkpointing.EVAL_KEYS:  # Evaluation settings do not change the features.
      config.pop(key, None)
    out = {"name": "cttp", "workdir": os.path.abspath(self.workdir), "step": self.step,
           "config": config}
    if self.bn_stats is not None:
      out["bn_stats"] = self.bn_stats
    if self.bn_stats_detail:
      out["bn_stats_detail"] = dict(self.bn_stats_detail)
    return out

  def _sensor_stats(self) -> dict[str, Any]:
    """sensor -> the running statistics it is embedded with."""
    stats = self.variables["batch_stats"]
    if self.bn_stats is not None:
      return stats
    return {s: cttp_lib.sensor_variables(self.model, self.variables["params"], stats, s)
            ["batch_stats"] for s in self.model.sensors}

  def batch_norm(self) -> BatchNormNet | None:
    """The network by its running statistics; None for a GroupNorm encoder."""
    params, stats = self.variables["params"], self._sensor_stats()
    if not jax.tree.leaves(stats):
      return None
    return BatchNormNet(CTTPForward(self.model), params, stats,
                        self.bn_stats or self.model.bn_running)

  def with_batch_stats(self, sensor_stats: Mapping[str, Any], mode: str,
                       detail: Mapping[str, Any] | None = None) -> "TrainedEncoder":
    """This run embedded with sensor_stats[sensor]; identity() gains bn_stats=mode
    (and bn_stats_detail, e.g. how they were recalibrated)."""
    variables = {"params": self.variables["params"], "batch_stats": dict(sensor_stats)}
    return dataclasses.replace(self, variables=variables, bn_stats=mode,
                               bn_stats_detail=dict(detail) if detail else None)

  def embed(self, images: np.ndarray, sensor: str, batch_size: int = 128
            ) -> tuple[np.ndarray, np.ndarray]:
    """(h, z) float32 numpy for preprocessed images [N, S, S, 3], in eval mode."""
    fn = functools.partial(embed_with_sensor_stats, CTTPForward(self.model))
    variables = {"params": self.variables["params"], "batch_stats": self._sensor_stats()}
    return batched_embed(fn, variables, images, sensor, batch_size)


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
  config = metrics_writer.read_config(workdir)
  model = train_lib.create_model(config)
  tx = train_lib.make_optimizer(config, total_steps=1)  # Only its state's structure matters.
  abstract = jax.eval_shape(lambda: train_lib.init_state(model, tx, config))
  state, saved_config, step = checkpointing.restore_state(workdir, abstract, step)
  config = ml_collections.ConfigDict(saved_config)
  variables = {"params": state.params, "batch_stats": state.batch_stats}
  return TrainedEncoder(model=model, variables=variables, config=config, step=int(step),
                        workdir=workdir)
