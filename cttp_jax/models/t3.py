"""T3-style tactile transformer (baseline): per-sensor ViT stems, a shared trunk.

    config = load_config(config_path('t3') + ':size=tiny')
    model = make_t3(config.model)
    variables = model.init(rng, {'bubble': xb, 'gelslim': xg})
    h = model.apply(variables, x, 'bubble', method=T3Model.encode)      # [B, D]
    h, z = model.apply(variables, x, 'bubble', method=T3Model.embed)    # z is h

"Transferable Tactile Transformers" (T3) gives each sensor its own encoder
stem (patch embedding + a few blocks) and shares one transformer trunk across
sensors; task heads read the trunk's cls token. The MAE pieces (masking,
decoder, norm-pix loss) are in `models/mae.py`, the pretraining heads and
losses in `models/t3_pretrainer.py`, the trainer in `cttp_jax/training/t3.py`
and the settings in `cttp_jax/configs/t3.py`.

Param names:
  stem_<sensor>/{patch_embed, pos_embedding (posemb='learn' only), block{i}}
  trunk/{cls, block{i}, encoder_norm}
  block{i}/{norm1, attn, norm2, mlp/{fc1, fc2}}, i counted from 1
"""

import dataclasses
from typing import Any, Mapping

import flax.linen as nn
import jax.numpy as jnp
import numpy as np

from data_prep import sensors as sensors_lib

# MAE/timm initialise every Linear with xavier_uniform and zero bias.
dense_init = nn.initializers.xavier_uniform()
# MAE's cls and mask tokens: normal(std=0.02).
token_init = nn.initializers.normal(0.02)

POSEMBS = ('sincos2d', 'learn')


def posemb_sincos_2d(h: int, w: int, dim: int, temperature: float = 10_000.0):
  """Fixed 2-D sin-cos position embedding [1, h*w, dim], row-major like patches.

  A quarter of the channels each for sin(y), cos(y), sin(x), cos(x), with MAE's
  frequencies 1 / temperature^(k / (dim/4)). Computed in numpy: a constant.
  """
  if dim % 4:
    raise ValueError(f'sincos2d position embedding needs dim % 4 == 0, got {dim}.')
  y, x = np.mgrid[:h, :w].astype(np.float64)
  omega = 1.0 / temperature ** (np.arange(dim // 4) / (dim // 4))
  y = y.reshape(-1, 1) * omega
  x = x.reshape(-1, 1) * omega
  emb = np.concatenate([np.sin(y), np.cos(y), np.sin(x), np.cos(x)], axis=1)
  return jnp.asarray(emb[None], jnp.float32)


# ---- modules ----

class MlpBlock(nn.Module):
  mlp_dim: int
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x):
    d = x.shape[-1]
    x = nn.Dense(self.mlp_dim, dtype=self.dtype, kernel_init=dense_init, name='fc1')(x)
    x = nn.gelu(x, approximate=False)  # timm's exact (erf) GELU
    return nn.Dense(d, dtype=self.dtype, kernel_init=dense_init, name='fc2')(x)


class EncoderBlock(nn.Module):
  """Pre-LN transformer block: x + MHSA(LN(x)), then x + MLP(LN(x))."""
  num_heads: int
  mlp_ratio: float = 4.0
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x):
    y = nn.LayerNorm(epsilon=1e-6, dtype=self.dtype, name='norm1')(x)
    y = nn.MultiHeadDotProductAttention(num_heads=self.num_heads, dtype=self.dtype,
                                        kernel_init=dense_init, name='attn')(y, y)
    x = x + y
    y = nn.LayerNorm(epsilon=1e-6, dtype=self.dtype, name='norm2')(x)
    y = MlpBlock(int(self.mlp_ratio * x.shape[-1]), dtype=self.dtype, name='mlp')(y)
    return x + y


def transformer_blocks(x, depth: int, num_heads: int, mlp_ratio: float, dtype):
  # Only called inside a compact __call__: linen makes the blocks children of
  # the module whose method is running.
  for i in range(depth):
    x = EncoderBlock(num_heads, mlp_ratio, dtype, name=f'block{i + 1}')(x)
  return x


class PatchStem(nn.Module):
  """One sensor's tokenizer: patch conv, position embedding, `depth` blocks.

  With `ids_keep` (MAE), only those patches go through the blocks; masking
  after the position embedding keeps each token's true position.
  """
  patch_size: int
  embed_dim: int
  depth: int
  num_heads: int
  mlp_ratio: float = 4.0
  posemb: str = 'sincos2d'
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x, ids_keep=None):
    p = self.patch_size
    if x.shape[1] % p or x.shape[2] % p:
      raise ValueError(f'Image size {x.shape[1:3]} is not divisible by patch size {p}.')
    x = nn.Conv(self.embed_dim, (p, p), strides=(p, p), padding='VALID', dtype=self.dtype,
                name='patch_embed')(x)
    b, h, w, d = x.shape
    x = x.reshape(b, h * w, d)
    if self.posemb == 'sincos2d':
      pos = posemb_sincos_2d(h, w, d)
    else:
      pos = self.param('pos_embedding', token_init, (1, h * w, d))
    x = x + pos.astype(x.dtype)
    if ids_keep is not None:
      x = jnp.take_along_axis(x, ids_keep[..., None], axis=1)
    return transformer_blocks(x, self.depth, self.num_heads, self.mlp_ratio, self.dtype)


class Trunk(nn.Module):
  """Shared blocks over [cls, sensor tokens], then the final LayerNorm."""
  depth: int
  num_heads: int
  mlp_ratio: float = 4.0
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, tokens):
    b, _, d = tokens.shape
    # One cls token for all sensors: it lives in the shared trunk, so a probe
    # on it reads the same learned query whichever stem produced the tokens.
    cls = self.param('cls', token_init, (1, 1, d)).astype(tokens.dtype)
    x = jnp.concatenate([jnp.broadcast_to(cls, (b, 1, d)), tokens], axis=1)
    x = transformer_blocks(x, self.depth, self.num_heads, self.mlp_ratio, self.dtype)
    return nn.LayerNorm(epsilon=1e-6, dtype=self.dtype, name='encoder_norm')(x)


class T3Model(nn.Module):
  """Per-sensor ViT stems + shared trunk; cls pooling.

  Attributes:
    patch_size, embed_dim, num_heads, mlp_ratio: ViT widths (paper 16/384/6/4).
    encoder_depth: blocks in each sensor's stem (paper 3).
    trunk_depth: blocks in the shared trunk (paper 9).
    posemb: 'sincos2d' (fixed, as MAE; any image size) or 'learn' (sized at init).
    sensors: one stem per key, params `stem_<sensor>`.
    dtype: compute dtype; params stay float32.

  There is no dropout or BatchNorm, so `train` only mirrors CTTPModel's signature.
  """
  patch_size: int = 16
  embed_dim: int = 384
  num_heads: int = 6
  encoder_depth: int = 3
  trunk_depth: int = 9
  mlp_ratio: float = 4.0
  posemb: str = 'sincos2d'
  sensors: tuple[str, ...] = sensors_lib.TOUCH2TOUCH
  dtype: Any = jnp.float32

  def setup(self):
    if self.posemb not in POSEMBS:
      raise ValueError(f'Unknown posemb {self.posemb!r}; expected one of {POSEMBS}.')
    if not self.sensors or len(set(self.sensors)) != len(self.sensors):
      raise ValueError(f'sensors must be non-empty and unique, got {self.sensors!r}.')
    self.stems = {s: PatchStem(self.patch_size, self.embed_dim, self.encoder_depth,
                               self.num_heads, self.mlp_ratio, self.posemb, self.dtype,
                               name=f'stem_{s}')
                  for s in self.sensors}
    self.trunk = Trunk(self.trunk_depth, self.num_heads, self.mlp_ratio, self.dtype,
                       name='trunk')

  def _check_sensor(self, sensor: str):
    if sensor not in self.sensors:
      raise ValueError(f'Unknown sensor {sensor!r}; this model has sensors {self.sensors}.')

  def tokens(self, x, sensor: str, train: bool = False, ids_keep=None):
    """Trunk output [B, 1 + L', D] after the final LayerNorm, cls first.
    L' = L, or ids_keep.shape[1] when MAE masking drops patches."""
    del train
    self._check_sensor(sensor)
    return self.trunk(self.stems[sensor](x, ids_keep))

  def tokens_all(self, inputs: Mapping[str, Any], train: bool = False,
                 ids_keep: Mapping[str, Any] | None = None):
    """`tokens` for every sensor in `inputs`, with the trunk run once.

    Stem outputs of equal shape are concatenated along the batch, so the trunk
    is one bigger call (and one copy in the compiled graph) instead of one per
    sensor. The trunk acts per example, so this equals per-sensor calls.
    """
    del train
    for s in inputs:
      self._check_sensor(s)
    ids_keep = ids_keep or {}
    stem = {s: self.stems[s](x, ids_keep.get(s)) for s, x in inputs.items()}
    if len({t.shape[1:] for t in stem.values()}) > 1:
      return {s: self.trunk(t) for s, t in stem.items()}
    joint = self.trunk(jnp.concatenate(list(stem.values()), axis=0))
    split_at = np.cumsum([t.shape[0] for t in stem.values()])[:-1]
    return dict(zip(stem, jnp.split(joint, split_at, axis=0)))

  def encode(self, x, sensor: str, train: bool = False):
    """The cls feature [B, embed_dim]: what probes and the pose head read."""
    return self.tokens(x, sensor, train)[:, 0]

  def embed(self, x, sensor: str, train: bool = False):
    """(h, z) like CTTPModel.embed. T3 has no projection head, so z = h: the cls
    feature serves both the h-probes and the z-retrieval metrics."""
    h = self.encode(x, sensor, train)
    return h, h

  def __call__(self, inputs: Mapping[str, Any], train: bool = False):
    """{'h': {sensor: [B, D]}} for every sensor in `inputs`; init with all sensors."""
    return {'h': {s: t[:, 0] for s, t in self.tokens_all(inputs, train).items()}}


MODEL_KEYS = tuple(f.name for f in dataclasses.fields(T3Model) if f.name not in ('parent', 'name'))


def make_t3(cfg: Mapping[str, Any]) -> T3Model:
  """T3Model from config.model (or any mapping); keys that are not T3Model
  fields (image_size, init settings, ...) are ignored."""
  kwargs = {k: v for k, v in dict(cfg).items() if k in MODEL_KEYS}
  if 'sensors' in kwargs:
    kwargs['sensors'] = tuple(kwargs['sensors'])
  return T3Model(**kwargs)
