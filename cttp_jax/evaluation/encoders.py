"""The paper's baseline encoders, behind the same interface as a CTTP run.

Each is a pure function fn(variables, x, sensor) -> (h, z) plus its variables
and an identity for the feature cache:
  * ResNet RI: the CTTP architecture at random initialisation.
  * ImageNet PT: a converted ImageNet ResNet-50 (cttp-convert-weights).
  * T3 (MAE / Class / Pose PT): the transformer's cls feature (z = h).
  * Raw pixels: the preprocessed frame itself, flattened (the probes' floor).
The ResNets expose their BatchNorm statistics (`batch_norm()`), so
evaluation.bn_stats can evaluate them under another statistics mode; they
start with one set for both sensors ('shared'). T3 has no BatchNorm ('none').
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from cttp_jax import inference
from cttp_jax.models import convert
from cttp_jax.models import cttp as cttp_lib
from cttp_jax.models import resnet
from cttp_jax.models import t3 as t3_lib
from cttp_jax.rundir import config_io
from cttp_jax.training import state as state_lib
from data_prep import sensors as sensors_lib

# How normalised sensor tensors become ImageNet-model inputs (see imagenet_input).
INPUT_MAPS = ("standardised", "clip")


@dataclasses.dataclass(frozen=True)
class JaxEncoder:
  """bn_forward is set for a BatchNorm network: then variables['batch_stats']
  holds one set per sensor and bn_mode names where they came from."""
  name: str
  image_size: int
  variables: Any
  fn: Callable  # jitted, sensor static: (variables, x, sensor) -> (h, z)
  ident: dict
  bn_forward: Callable | None = None
  bn_mode: str = "none"

  def identity(self) -> dict[str, Any]:
    return dict(self.ident, name=self.name)

  @property
  def sensors(self) -> tuple[str, ...] | None:
    """A BatchNorm network embeds the sensors it has statistics for; others any."""
    if self.bn_forward is None:
      return None
    return tuple(self.variables["batch_stats"])

  def embed(self, images: np.ndarray, sensor: str, batch_size: int = 128):
    return inference.batched_embed(self.fn, self.variables, images, sensor, batch_size)

  def batch_norm(self) -> inference.BatchNormNet | None:
    if self.bn_forward is None or not jax.tree.leaves(self.variables["batch_stats"]):
      return None
    return inference.BatchNormNet(self.bn_forward, self.variables["params"],
                                  self.variables["batch_stats"], self.bn_mode)

  def with_batch_stats(self, sensor_stats: Mapping[str, Any], mode: str,
                       detail: Mapping[str, Any] | None = None) -> "JaxEncoder":
    """This encoder with sensor_stats[sensor]; identity() gains bn_stats=mode
    (and bn_stats_detail, e.g. how they were recalibrated)."""
    if self.bn_forward is None:
      raise ValueError(f"{self.name} has no BatchNorm statistics to replace.")
    variables = {"params": self.variables["params"], "batch_stats": dict(sensor_stats)}
    ident = dict(self.ident, bn_stats=mode)
    if detail:
      ident["bn_stats_detail"] = dict(detail)
    return dataclasses.replace(self, variables=variables, bn_mode=mode, ident=ident)


def _batch_norm_encoder(name: str, image_size: int, forward: Callable, params,
                        sensor_stats: Mapping[str, Any], ident: dict) -> JaxEncoder:
  return JaxEncoder(name, int(image_size), {"params": params, "batch_stats": dict(sensor_stats)},
                    functools.partial(inference.embed_with_sensor_stats, forward), ident,
                    bn_forward=forward, bn_mode="shared")


def random_init(config: ml_collections.ConfigDict, seed: int | None = None) -> JaxEncoder:
  """The CTTP model of `config`, untrained (BatchNorm at its initial statistics)."""
  config = ml_collections.ConfigDict(config.to_dict())
  if seed is not None:
    config.seed = seed
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, total_steps=1)
  state = state_lib.init_state(model, tx, config)
  # Initial statistics are the same for every sensor: one set, shared.
  stats = cttp_lib.sensor_variables(model, state.params, state.batch_stats,
                                    model.sensors[0])["batch_stats"]
  model_config = config_io.config_to_dict(config)["model"]
  return _batch_norm_encoder("resnet_ri", config.data.image_size, inference.CTTPForward(model),
                             state.params, {s: stats for s in model.sensors},
                             {"model": model_config, "seed": config.seed})


def imagenet_input(x, norm: Mapping[str, Any], input_map: str = "standardised"):
  """Sensor-normalised tensors (per-channel z-scores of the train split) -> the
  input a converted ImageNet model expects (norm: its input_normalisation).

  'standardised' reads a z-score as one of ImageNet's: pixel = mean + std * x
  with ImageNet's RGB pixel mean/std, unclipped, then the model's own
  normalisation, so torchvision weights see x itself (ImageNet-normalised
  pixels are z-scores too) and Keras' caffe-mode weights 255 * std * x (+ the
  small gap between the two mean conventions). No value saturates. 'clip' is
  the former map, clip(0.5 + 0.25 x, 0, 1): it saturates every |x| > 2, which
  on the demo train split at 128 px is 7.5% of GelSlim values (the contact
  signal; they span -8.9 to +11.1) and 0.5% of Bubble values.
  """
  if input_map == "standardised":
    imagenet = convert.INPUT_NORMALISATION["torchvision"]  # ImageNet's RGB mean/std in [0, 1].
    mean, std = (jnp.asarray(imagenet[k], jnp.float32) for k in ("mean", "std"))
    pixels = mean + std * x
  elif input_map == "clip":
    pixels = jnp.clip(0.5 + 0.25 * x, 0.0, 1.0)
  else:
    raise ValueError(f"Unknown input_map {input_map!r}; expected one of {INPUT_MAPS}.")
  return convert.normalise_input(pixels, norm)


@dataclasses.dataclass(frozen=True)
class ImageNetForward:
  """A converted ResNet-50 on mapped sensor tensors; h = z = its pooled feature.
  norm is the conversion's input_normalisation as sorted (key, value) pairs."""
  model: resnet.ResNet
  norm: tuple
  input_map: str

  def __call__(self, variables, x, sensor: str, train: bool = False):
    del sensor  # One network for both sensors, as the authors' baseline.
    h = self.model.apply(variables, imagenet_input(x, dict(self.norm), self.input_map),
                         train=train, mutable=["batch_stats"] if train else False)
    h = h[0] if train else h
    return h, h


def _hashable(value):
  return tuple(value) if isinstance(value, list) else value


def imagenet_from_variables(model: resnet.ResNet, params, batch_stats, meta: Mapping[str, Any],
                            image_size: int, input_map: str = "standardised",
                            sensors: Sequence[str] = sensors_lib.TOUCH2TOUCH) -> JaxEncoder:
  """The ImageNet baseline from in-memory weights and conversion metadata; one set
  of BatchNorm statistics, ImageNet's, for each of `sensors`."""
  if input_map not in INPUT_MAPS:
    raise ValueError(f"Unknown input_map {input_map!r}; expected one of {INPUT_MAPS}.")
  norm = tuple(sorted((k, _hashable(v)) for k, v in meta["input_normalisation"].items()))
  forward = ImageNetForward(model, norm, input_map)
  return _batch_norm_encoder("imagenet_pt", image_size, forward, params,
                             {s: batch_stats for s in sensors},
                             {"converted": dict(meta), "input_map": input_map})


def imagenet(converted_dir: str, image_size: int, input_map: str = "standardised",
             sensors: Sequence[str] = sensors_lib.TOUCH2TOUCH) -> JaxEncoder:
  """A converted ImageNet ResNet-50 (cttp-convert-weights) for `sensors`; h = z = its
  2048-d pooled feature. Inputs are mapped by `imagenet_input`."""
  params, batch_stats, meta = convert.load_converted(converted_dir)
  model = resnet.make_resnet("resnet50", **convert.MODEL_KWARGS[meta["source"]])
  return imagenet_from_variables(model, params, batch_stats, meta, image_size, input_map,
                                 sensors)


def t3(backbone_params, model_cfg: dict, mode: str, ident: dict) -> JaxEncoder:
  """A pretrained T3 backbone; h = z = the cls feature. No BatchNorm."""
  model = t3_lib.make_t3(model_cfg)

  @functools.partial(jax.jit, static_argnums=2)
  def fn(variables, x, sensor):
    return model.apply(variables, x, sensor, method=t3_lib.T3Model.embed)

  return JaxEncoder(f"t3_{mode}", int(model_cfg["image_size"]), {"params": backbone_params}, fn,
                    dict(ident, mode=mode, model=model_cfg))


@functools.partial(jax.jit, static_argnums=2)
def _flatten(variables, x, sensor):
  del variables, sensor
  h = x.reshape(x.shape[0], -1)
  return h, h


def raw_pixels(image_size: int) -> JaxEncoder:
  """h = z = the preprocessed [S, S, 3] sensor tensor flattened: a linear probe on it
  is the floor that any learned encoder must beat. No parameters, no BatchNorm."""
  return JaxEncoder("raw_pixels", int(image_size), {}, _flatten, {"image_size": int(image_size)})
