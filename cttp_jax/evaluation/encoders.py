"""The paper's baseline encoders, behind the same interface as a CTTP run.

Each is a pure function fn(variables, x, sensor) -> (h, z) plus its variables
and an identity for the feature cache:
  * ResNet RI: the CTTP architecture at random initialisation.
  * ImageNet PT: a converted ImageNet ResNet-50 (cttp-convert-weights).
  * T3 (MAE / Class / Pose PT): the transformer's cls feature (z = h).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from cttp_jax import inference
from cttp_jax import metrics_writer
from cttp_jax import train as train_lib
from cttp_jax.models import convert
from cttp_jax.models import cttp as cttp_lib
from cttp_jax.models import resnet
from cttp_jax.models import t3 as t3_lib


@dataclasses.dataclass(frozen=True)
class JaxEncoder:
  name: str
  image_size: int
  variables: Any
  fn: Callable  # jitted, sensor static: (variables, x, sensor) -> (h, z)
  ident: dict

  def identity(self) -> dict[str, Any]:
    return dict(self.ident, name=self.name)

  def embed(self, images: np.ndarray, sensor: str, batch_size: int = 128):
    return inference.batched_embed(self.fn, self.variables, images, sensor, batch_size)


def random_init(config: ml_collections.ConfigDict, seed: int | None = None) -> JaxEncoder:
  """The CTTP model of `config`, untrained (BatchNorm at its initial statistics)."""
  config = ml_collections.ConfigDict(config.to_dict())
  if seed is not None:
    config.seed = seed
  model = train_lib.create_model(config)
  tx = train_lib.make_optimizer(config, total_steps=1)
  state = train_lib.init_state(model, tx, config)

  @functools.partial(jax.jit, static_argnums=2)
  def fn(variables, x, sensor):
    sensor_vars = cttp_lib.sensor_variables(model, variables["params"], variables["batch_stats"],
                                            sensor)
    return model.apply(sensor_vars, x, sensor, method=cttp_lib.CTTPModel.embed)

  model_config = metrics_writer.config_to_dict(config)["model"]
  return JaxEncoder("resnet_ri", config.data.image_size,
                    {"params": state.params, "batch_stats": state.batch_stats}, fn,
                    {"model": model_config, "seed": config.seed})


def imagenet(converted_dir: str, image_size: int) -> JaxEncoder:
  """A converted ImageNet ResNet-50; h = z = its 2048-d pooled feature.

  Our inputs are sensor-normalised (about zero mean, unit std per channel);
  they are mapped to [0, 1]-range pixels as 0.5 + 0.25 x before the model's
  own ImageNet input normalisation (from the conversion metadata).
  """
  params, batch_stats, meta = convert.load_converted(converted_dir)
  model = resnet.make_resnet("resnet50", **convert.MODEL_KWARGS[meta["source"]])
  norm = meta["input_normalisation"]

  @functools.partial(jax.jit, static_argnums=2)
  def fn(variables, x, sensor):
    del sensor  # One network for both sensors, as the authors' baseline.
    pixels = jnp.clip(0.5 + 0.25 * x, 0.0, 1.0)
    h = model.apply(variables, convert.normalise_input(pixels, norm), train=False)
    return h, h

  return JaxEncoder("imagenet_pt", image_size, {"params": params, "batch_stats": batch_stats},
                    fn, {"converted": meta})


def t3(backbone_params, model_cfg: dict, mode: str, ident: dict) -> JaxEncoder:
  """A pretrained T3 backbone; h = z = the cls feature."""
  model = t3_lib.make_t3(model_cfg)

  @functools.partial(jax.jit, static_argnums=2)
  def fn(variables, x, sensor):
    return model.apply(variables, x, sensor, method=t3_lib.T3Model.embed)

  return JaxEncoder(f"t3_{mode}", int(model_cfg["image_size"]), {"params": backbone_params}, fn,
                    dict(ident, mode=mode, model=model_cfg))
