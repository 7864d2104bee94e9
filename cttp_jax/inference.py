"""Loading a trained run's encoder and embedding arrays with it.

    encoder = inference.load_run("runs/demo")
    h, z = encoder.embed(images, "bubble")      # preprocessed NHWC float32

    frames = inference.load_encoder("runs/demo")          # or an export, encoder.pt
    out = frames.embed("gelslim", rgb_uint8, reference=unpressed)   # raw frames
    out["h"], out["z"]                                    # [N, D] float32

Used by evaluation, notebooks and `cttp-embed`. The run's own config (saved
in its checkpoint) rebuilds the model, so no config file is needed; raw
frames get the run's preprocessing (data/frames.py).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from cttp_jax.data import frames as frames_lib
from cttp_jax.data import preprocess as preprocess_lib
from cttp_jax.models import cttp as cttp_lib
from cttp_jax.rundir import checkpointing
from cttp_jax.rundir import config_io
from cttp_jax.training import state as state_lib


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

  @property
  def sensors(self) -> tuple[str, ...]:
    """The sensors the run was trained on: the only ones it embeds."""
    return tuple(self.model.sensors)

  def identity(self) -> dict[str, Any]:
    """Names this encoder exactly: its training config and checkpoint step
    (and the BatchNorm statistics mode, when one was chosen)."""
    config = config_io.config_to_dict(self.config)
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
  config = config_io.read_config(workdir)
  if "pretraining" in config:  # Its parameters have no CTTP encoder to load.
    raise ValueError(f"{workdir} is a T3 run (cttp-t3-train), not a CTTP one; evaluate its "
                     f"backbone with cttp-eval --workdir {workdir}")
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, total_steps=1)  # Only its state's structure matters.
  abstract = jax.eval_shape(lambda: state_lib.init_state(model, tx, config))
  state, saved_config, step = checkpointing.restore_state(workdir, abstract, step)
  config = ml_collections.ConfigDict(saved_config)
  variables = {"params": state.params, "batch_stats": state.batch_stats}
  return TrainedEncoder(model=model, variables=variables, config=config, step=int(step),
                        workdir=workdir)


def run_preprocessing(workdir: str, config: ml_collections.ConfigDict) -> dict[str, Any]:
  """The preprocessing a run was trained with: its preprocessing.json, or for a
  run from before that file, the one of the dataset its config names."""
  path = os.path.join(workdir, preprocess_lib.RUN_FILE)
  if os.path.exists(path):
    with open(path) as f:
      return json.load(f)
  from cttp_jax.data import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.data import pipeline  # pylint: disable=g-import-not-at-top
  try:
    ds = dataset_lib.open_dataset(config.data.dir)
  except dataset_lib.DatasetError as e:
    raise FileNotFoundError(
        f"{workdir} has no {preprocess_lib.RUN_FILE} (a run from before it was written) and "
        f"the dataset its config names cannot be opened for its statistics: {e}") from e
  return pipeline.describe_preprocessing(ds, config.data.image_size)


@dataclasses.dataclass(frozen=True)
class FrameEncoder:
  """A run's (or an export's) encoder on frames as the sensors produce them.
  run_identity names the run (TrainedEncoder.identity(); an export's adds its path)."""
  encoder: TrainedEncoder
  preprocessing: Mapping[str, Any]
  run_identity: Mapping[str, Any]

  def identity(self) -> dict[str, Any]:
    return dict(self.run_identity)

  def embed(self, sensor: str, frames, reference=None, batch_size: int = 64
            ) -> dict[str, np.ndarray]:
    """{"h": [N, D], "z": [N, d]} float32 for N raw frames of `sensor`
    (data/frames.py says what each sensor's frames and reference are)."""
    if not isinstance(batch_size, int) or batch_size <= 0:
      raise frames_lib.FrameError(f"batch_size: expected a positive integer, got {batch_size!r}")
    images = frames_lib.prepare(sensor, frames, reference, self.preprocessing)
    h, z = self.encoder.embed(images, sensor, batch_size=min(batch_size, len(images)))
    return {"h": h, "z": z}


def load_encoder(run_or_export: str, step: int | None = None) -> FrameEncoder:
  """A run directory (at `step`, default its latest checkpoint) or a file
  written by cttp-export (.pt, .safetensors) -> FrameEncoder."""
  if os.path.isdir(run_or_export):
    encoder = load_run(run_or_export, step)
    return FrameEncoder(encoder, run_preprocessing(run_or_export, encoder.config),
                        encoder.identity())
  if not os.path.isfile(run_or_export):
    raise FileNotFoundError(f"{run_or_export}: no run directory or export file there")
  from cttp_jax.models import export as export_lib  # pylint: disable=g-import-not-at-top
  model, variables, meta = export_lib.to_flax(run_or_export)
  run = meta["run"]
  encoder = TrainedEncoder(model=model, variables=variables,
                           config=ml_collections.ConfigDict(run["config"]), step=int(run["step"]),
                           workdir=run_or_export)
  return FrameEncoder(encoder, meta["preprocessing"],
                      {**run, "export": os.path.abspath(run_or_export)})
