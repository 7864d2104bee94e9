"""CTTP: encoder(s) + shared projection head over K >= 2 paired tactile sensors.

    model = CTTPModel(encoder={'name': 'resnet50'})
    variables = model.init(rng, {'bubble': xb, 'gelslim': xg}, train=False)
    out, updates = model.apply(variables, batch, train=True, mutable=['batch_stats'])
    out['h'][sensor], out['z'][sensor], out['temperature']
    h, z = model.apply(variables, x, 'bubble', method=CTTPModel.embed)
"""

from typing import Any, Mapping

from flax.core import FrozenDict
import flax.linen as nn
import jax.numpy as jnp
import numpy as np

from data_prep import sensors as sensors_lib
from cttp_jax.models.heads import ProjectionHead
from cttp_jax.models.resnet import make_resnet

BN_MODES = ('per_sensor', 'joint')
BN_RUNNING = ('per_sensor', 'shared')


class CTTPModel(nn.Module):
  """Attributes:
    encoder: kwargs of `make_resnet`, including its `name` ('resnet50', ...).
    sensors: sensor keys, in the order used for stacking and BN updates.
    share_encoder: one ResNet (param `encoder`) for all sensors, as the authors
      did; else one per sensor (params `encoder_<sensor>`).
    bn_mode: 'per_sensor' calls the encoder once per sensor batch, so in
      training BatchNorm normalises each sensor with its own batch statistics
      (the authors' code); 'joint' runs all sensors as one concatenated batch.
    head_*: the projection head shared by all sensors.
    learnable_temperature: learn log(t), with t clipped to [min, max]; else t
      is the constant init_temperature.
    learnable_bias: learn a logit bias (param `logit_bias`, from init_bias), as
      the sigmoid loss needs; else the bias is 0.
    bn_running: where BatchNorm's running statistics live, read by `apply_model`
      and `sensor_variables` (the module itself holds one set): 'per_sensor'
      keeps one set per sensor, so at evaluation each sensor is normalised as
      in training (only with bn_mode='per_sensor'); 'shared' keeps one set
      updated by every sensor in turn, which is what calling one torch encoder
      per sensor does, so evaluation uses statistics mixed across sensors.
  """
  encoder: Mapping[str, Any]
  sensors: tuple[str, ...] = sensors_lib.TOUCH2TOUCH
  share_encoder: bool = True
  bn_mode: str = 'per_sensor'
  head_hidden_dim: int = 2048
  head_out_dim: int = 64
  head_use_bias: bool = False
  learnable_temperature: bool = False
  init_temperature: float = 0.5
  min_temperature: float = 0.01
  max_temperature: float = 1.0
  bn_running: str = 'shared'
  learnable_bias: bool = False
  init_bias: float = -10.0

  def __post_init__(self):
    # A dict or ConfigDict field would make the module unhashable (jax.jit
    # static args, nn.jit); freeze it, with lists (stage_sizes) as tuples.
    object.__setattr__(self, 'encoder', FrozenDict(
        {k: tuple(v) if isinstance(v, list) else v for k, v in self.encoder.items()}))
    super().__post_init__()

  def setup(self):
    self._check_config()
    kwargs = dict(self.encoder.items())
    arch = kwargs.pop('name')
    if self.share_encoder:
      shared = make_resnet(arch, **kwargs, name='encoder')
      self._encoders = {s: shared for s in self.sensors}
    else:
      self._encoders = {s: make_resnet(arch, **kwargs, name=f'encoder_{s}')
                        for s in self.sensors}
    self.head = ProjectionHead(hidden_dim=self.head_hidden_dim, out_dim=self.head_out_dim,
                               use_bias=self.head_use_bias,
                               dtype=kwargs.get('dtype', jnp.float32))
    if self.learnable_temperature:
      self.log_temperature = self.param(
          'log_temperature',
          lambda _: jnp.log(jnp.asarray(self.init_temperature, jnp.float32)))
    if self.learnable_bias:
      self._logit_bias = self.param(
          'logit_bias', lambda _: jnp.asarray(self.init_bias, jnp.float32))

  def _check_config(self):
    if self.bn_mode not in BN_MODES:
      raise ValueError(f'Unknown bn_mode {self.bn_mode!r}; expected one of {BN_MODES}.')
    if self.bn_running not in BN_RUNNING:
      raise ValueError(f'Unknown bn_running {self.bn_running!r}; expected one of {BN_RUNNING}.')
    if self.bn_running == 'per_sensor' and self.bn_mode == 'joint':
      raise ValueError("bn_running='per_sensor' needs bn_mode='per_sensor': a joint batch "
                       "has one set of statistics.")
    if self.bn_mode == 'joint' and not self.share_encoder:
      raise ValueError("bn_mode='joint' needs share_encoder=True: separate encoders "
                       'cannot run as one concatenated batch.')
    if not self.sensors or len(set(self.sensors)) != len(self.sensors):
      raise ValueError(f'sensors must be non-empty and unique, got {self.sensors!r}.')
    if 'name' not in self.encoder:
      raise ValueError(f"encoder config needs a 'name' (e.g. 'resnet50'), got {dict(self.encoder)!r}.")
    if not 0 < self.min_temperature <= self.init_temperature <= self.max_temperature:
      raise ValueError('Need 0 < min_temperature <= init_temperature <= max_temperature, got '
                       f'{self.min_temperature}, {self.init_temperature}, {self.max_temperature}.')

  def _check_sensor(self, sensor: str):
    if sensor not in self.sensors:
      raise ValueError(f'Unknown sensor {sensor!r}; this model has sensors {self.sensors}.')

  def temperature(self):
    """The softmax temperature as a float32 scalar."""
    if not self.learnable_temperature:
      return jnp.asarray(self.init_temperature, jnp.float32)
    # Clipping (not a reparameterisation) so t can sit exactly at a bound.
    return jnp.clip(jnp.exp(self.log_temperature), self.min_temperature, self.max_temperature)

  def logit_bias(self):
    """The sigmoid loss's logit bias as a float32 scalar (0 unless learnable)."""
    if not self.learnable_bias:
      return jnp.zeros((), jnp.float32)
    return self._logit_bias

  def embed(self, x, sensor: str, train: bool = False):
    """(h, z) of one sensor's batch; for evaluation and feature extraction."""
    self._check_sensor(sensor)
    h = self._encoders[sensor](x, train)
    return h, self.head(h)

  def __call__(self, inputs: Mapping[str, Any], train: bool):
    for s in inputs:
      self._check_sensor(s)
    missing = [s for s in self.sensors if s not in inputs]
    if missing:
      raise ValueError(f'Missing inputs for sensors {missing}; got {sorted(inputs)}.')

    if self.bn_mode == 'per_sensor':
      h = {s: self._encoders[s](inputs[s], train) for s in self.sensors}
    else:
      xs = [inputs[s] for s in self.sensors]
      shapes = {s: x.shape[1:] for s, x in zip(self.sensors, xs)}
      if len(set(shapes.values())) > 1:
        raise ValueError(f"bn_mode='joint' needs equal per-example shapes, got {shapes}.")
      joint = self._encoders[self.sensors[0]](jnp.concatenate(xs, axis=0), train)
      split_at = np.cumsum([x.shape[0] for x in xs])[:-1]
      h = dict(zip(self.sensors, jnp.split(joint, split_at, axis=0)))
    z = {s: self.head(h[s]) for s in self.sensors}
    return {'h': h, 'z': z, 'temperature': self.temperature()}


def stack_embeddings(z: Mapping[str, Any], sensors: tuple[str, ...]):
  """Sensor-keyed [N, D] embeddings -> [N, K, D] in `sensors` order, as the losses take."""
  return jnp.stack([z[s] for s in sensors], axis=1)


def loss_scalars(model: CTTPModel, params):
  """(temperature, logit bias) of the loss, from the parameters alone."""
  variables = {'params': params}
  return (model.apply(variables, method=CTTPModel.temperature),
          model.apply(variables, method=CTTPModel.logit_bias))


def separate_running_stats(model: CTTPModel) -> bool:
  return model.bn_running == 'per_sensor'


def init_batch_stats(model: CTTPModel, batch_stats):
  """The initial running statistics: one copy per sensor when they are separate."""
  if separate_running_stats(model):
    return {s: batch_stats for s in model.sensors}
  return batch_stats


def sensor_variables(model: CTTPModel, params, batch_stats, sensor: str):
  """Variables for embedding `sensor` (its own running statistics if separate)."""
  if separate_running_stats(model):
    if sensor not in batch_stats:
      raise ValueError(f'No running statistics for sensor {sensor!r}; have {sorted(batch_stats)}.')
    batch_stats = batch_stats[sensor]
  return {'params': params, 'batch_stats': batch_stats}


def apply_model(model: CTTPModel, params, batch_stats, inputs: Mapping[str, Any], train: bool):
  """Forward pass over all sensors -> (out, new_batch_stats); out as __call__'s.

  With separate running statistics each sensor is its own apply with its own
  statistics; the parameters (shared encoder, head) are the same tree, so
  gradients from both sensors meet in it.
  """
  if not separate_running_stats(model):
    out, updates = model.apply({'params': params, 'batch_stats': batch_stats}, inputs,
                               train=train, mutable=['batch_stats'])
    return out, updates['batch_stats']
  unknown = [s for s in inputs if s not in model.sensors]
  if unknown:
    raise ValueError(f'Unknown sensor(s) {unknown}; this model has sensors {model.sensors}.')
  h, z, new_stats = {}, {}, {}
  for s in model.sensors:
    if s not in inputs:
      raise ValueError(f'Missing inputs for sensors {[x for x in model.sensors if x not in inputs]}; '
                       f'got {sorted(inputs)}.')
    (h[s], z[s]), updates = model.apply(sensor_variables(model, params, batch_stats, s),
                                        inputs[s], s, train, method=CTTPModel.embed,
                                        mutable=['batch_stats'])
    new_stats[s] = updates['batch_stats']
  temperature = model.apply({'params': params}, method=CTTPModel.temperature)
  return {'h': h, 'z': z, 'temperature': temperature}, new_stats
