"""ResNet-18/34/50 encoders (no classifier) in flax.linen.

Used as pure functions: `variables = model.init(rng, x, train=False)` and
`h = model.apply(variables, x, train=...)`. The layout follows torchvision
(so its ImageNet weights and the authors' from-scratch setup map one-to-one)
with a `variant='v1'` switch for Keras' ResNet50, which strides the first 1x1
conv of a bottleneck instead of the 3x3.

Parameter names are stable because a converter maps checkpoints onto them:
  stem_conv, stem_norm,
  stage{i}_block{j}/{conv1,conv2,conv3,norm1,norm2,norm3,proj_conv,proj_norm}
with i and j counted from 1 (torchvision `layer{i}.{j-1}`, Keras
`conv{i+1}_block{j}`).
"""

import functools
from typing import Any, Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from cttp_jax.models import conv_grad

ModuleDef = Callable[..., nn.Module]

# torchvision's conv init: kaiming_normal_(mode='fan_out', nonlinearity='relu'),
# an untruncated normal. Matches the authors' random-init training.
conv_kernel_init = nn.initializers.variance_scaling(2.0, 'fan_out', 'normal')

BLOCKS = ('basic', 'bottleneck')
NORMS = ('batch', 'group')
VARIANTS = ('v1.5', 'v1')
WEIGHT_GRADS = ('xla', 'dots')  # How a conv's weight gradient is computed (conv_grad.py).

# name -> (stage_sizes, block)
ARCHITECTURES = {
    'resnet18': ((2, 2, 2, 2), 'basic'),
    'resnet34': ((3, 4, 6, 3), 'basic'),
    'resnet50': ((3, 4, 6, 3), 'bottleneck'),
}

_EXPANSION = {'basic': 1, 'bottleneck': 4}


def _check_choice(field: str, value: Any, allowed: Sequence[Any]) -> None:
  if value not in allowed:
    raise ValueError(f'Unknown {field} {value!r}; expected one of {tuple(allowed)}.')


def _pad(kernel_size: int) -> tuple[tuple[int, int], tuple[int, int]]:
  # Symmetric torch-style padding; 'SAME' would pad (0, 1) for stride 2 on even
  # inputs and shift every feature map by half a pixel relative to torchvision.
  p = kernel_size // 2
  return ((p, p), (p, p))


def largest_divisor_at_most(n: int, limit: int) -> int:
  """The number of GroupNorm groups: `limit` clamped so that it divides `n`."""
  for g in range(min(n, limit), 0, -1):
    if n % g == 0:
      return g
  return 1


class WSConv(nn.Module):
  """Conv with weight standardisation (zero mean, unit variance per output
  filter), the companion of GroupNorm in BiT-style ResNets."""
  features: int
  kernel_size: tuple[int, int]
  strides: tuple[int, int] = (1, 1)
  padding: Any = 'VALID'
  use_bias: bool = False  # accepted so WSConv is a drop-in for nn.Conv
  dtype: Any = jnp.float32
  kernel_init: Callable = conv_kernel_init
  epsilon: float = 1e-5

  @nn.compact
  def __call__(self, x):
    in_features = x.shape[-1]
    kernel = self.param('kernel', self.kernel_init,
                        (*self.kernel_size, in_features, self.features), jnp.float32)
    mean = jnp.mean(kernel, axis=(0, 1, 2), keepdims=True)
    var = jnp.var(kernel, axis=(0, 1, 2), keepdims=True)
    kernel = (kernel - mean) * jax.lax.rsqrt(var + self.epsilon)
    y = jax.lax.conv_general_dilated(
        x.astype(self.dtype), kernel.astype(self.dtype),
        window_strides=self.strides, padding=self.padding,
        dimension_numbers=('NHWC', 'HWIO', 'NHWC'))
    if self.use_bias:
      y = y + self.param('bias', nn.initializers.zeros, (self.features,), jnp.float32)
    return y


def materialize(x, kernel):
  """x unchanged, bit for bit, but computed once into its own buffer.

  XLA CPU fuses the cheap BatchNorm/ReLU/residual-add chain that produces a
  conv input into every consumer, and in the backward pass those consumers are
  the transposes feeding the weight-gradient convs: each one then re-reads the
  whole chain back to the last conv (up to 3 conv outputs) in transposed
  order. A float divide counts as expensive, so XLA will not duplicate it;
  dividing by a runtime 1 (derived from the finite kernel, so not
  constant-folded away) stores x once. This made the CPU train step 1.1-1.25x
  faster on the demo model and 1.3x on ResNet-50 (docs/reports/cpu_benchmarks/report.md).
  """
  one = jnp.sign(jnp.abs(jax.lax.stop_gradient(kernel).ravel()[0]) + 1).astype(x.dtype)
  return x / one


class Conv(nn.Module):
  """A bias-free conv with nn.Conv's parameter ('kernel', HWIO float32) and an
  optional `materialize` of its input."""
  features: int
  kernel_size: tuple[int, int]
  strides: tuple[int, int] = (1, 1)
  padding: Any = 'VALID'
  use_bias: bool = False  # ResNet convs have none; accepted for the shared partial.
  dtype: Any = jnp.float32
  kernel_init: Callable = conv_kernel_init
  materialize_input: bool = False
  weight_grad: str = 'xla'

  @nn.compact
  def __call__(self, x):
    if self.use_bias:
      raise ValueError('resnet.Conv has no bias.')
    _check_choice('conv_weight_grad', self.weight_grad, WEIGHT_GRADS)
    kernel = self.param('kernel', self.kernel_init,
                        (*self.kernel_size, x.shape[-1], self.features), jnp.float32)
    x = jnp.asarray(x, self.dtype)
    if self.materialize_input:
      x = materialize(x, kernel)
    if self.weight_grad == 'dots':
      padding = self.padding if isinstance(self.padding, str) else tuple(map(tuple, self.padding))
      return conv_grad.conv(x, kernel.astype(self.dtype), tuple(self.strides), padding)
    return jax.lax.conv_general_dilated(
        x, kernel.astype(self.dtype), window_strides=self.strides, padding=self.padding,
        dimension_numbers=('NHWC', 'HWIO', 'NHWC'))


def _make_norm(features: int, *, name: str, kind: str, train: bool, groups: int,
               momentum: float, epsilon: float, dtype: Any,
               zero_init: bool = False) -> nn.Module:
  """One normalisation layer. `features` is needed to clamp GroupNorm groups."""
  scale_init = nn.initializers.zeros if zero_init else nn.initializers.ones
  if kind == 'batch':
    return nn.BatchNorm(use_running_average=not train, momentum=momentum,
                        epsilon=epsilon, dtype=dtype, param_dtype=jnp.float32,
                        scale_init=scale_init, name=name)
  return nn.GroupNorm(num_groups=largest_divisor_at_most(features, groups),
                      epsilon=epsilon, dtype=dtype, param_dtype=jnp.float32,
                      scale_init=scale_init, name=name)


def _shortcut(x, out_features: int, strides: int, conv: ModuleDef, norm: ModuleDef):
  """Identity, or torchvision's 1x1 conv + norm projection when shapes change."""
  if strides == 1 and x.shape[-1] == out_features:
    return x
  x = conv(out_features, (1, 1), (strides, strides), padding='VALID', name='proj_conv')(x)
  return norm(out_features, name='proj_norm')(x)


class _ResidualBlock(nn.Module):
  """The fields both residual blocks take from ResNet."""
  features: int
  strides: int
  conv: ModuleDef
  norm: ModuleDef
  variant: str = 'v1.5'
  zero_init_residual: bool = False


class BasicBlock(_ResidualBlock):
  """Two 3x3 convs (ResNet-18/34). `variant` does not apply here."""

  @nn.compact
  def __call__(self, x):
    s = (self.strides, self.strides)
    y = self.conv(self.features, (3, 3), s, padding=_pad(3), name='conv1')(x)
    y = nn.relu(self.norm(self.features, name='norm1')(y))
    y = self.conv(self.features, (3, 3), padding=_pad(3), name='conv2')(y)
    y = self.norm(self.features, name='norm2', zero_init=self.zero_init_residual)(y)
    return nn.relu(y + _shortcut(x, self.features, self.strides, self.conv, self.norm))


class BottleneckBlock(_ResidualBlock):
  """1x1 -> 3x3 -> 1x1 (x4). v1.5 strides the 3x3 (torchvision), v1 the first
  1x1 (Keras); the parameter shapes are the same."""

  @nn.compact
  def __call__(self, x):
    s = (self.strides, self.strides)
    s1, s3 = (s, (1, 1)) if self.variant == 'v1' else ((1, 1), s)
    out_features = self.features * _EXPANSION['bottleneck']
    y = self.conv(self.features, (1, 1), s1, padding='VALID', name='conv1')(x)
    y = nn.relu(self.norm(self.features, name='norm1')(y))
    y = self.conv(self.features, (3, 3), s3, padding=_pad(3), name='conv2')(y)
    y = nn.relu(self.norm(self.features, name='norm2')(y))
    y = self.conv(out_features, (1, 1), padding='VALID', name='conv3')(y)
    y = self.norm(out_features, name='norm3', zero_init=self.zero_init_residual)(y)
    return nn.relu(y + _shortcut(x, out_features, self.strides, self.conv, self.norm))


class ResNet(nn.Module):
  """ResNet trunk returning the global-average-pooled feature h.

  Attributes:
    stage_sizes: blocks per stage, e.g. (2, 2, 2, 2) or (3, 4, 6, 3).
    block: 'basic' or 'bottleneck'.
    width: filters of the stem and first stage; stage i has width * 2**i.
    norm: 'batch' (BatchNorm) or 'group' (GroupNorm + weight-standardised convs).
    groups: GroupNorm groups, clamped to a divisor of the channel count.
    variant: 'v1.5' (torchvision) or 'v1' (Keras); only bottlenecks differ.
    small_input_stem: 3x3 stride-1 stem conv and no max-pool, for small inputs.
    zero_init_residual: zero-init the last norm scale of each block.
    dtype: compute dtype; parameters are always float32.
    materialize_conv_inputs: store each conv input once (see `materialize`);
      None turns it on where the default backend is the CPU. The values are
      the same either way.
    conv_weight_grad: 'xla' (autodiff) or 'dots' (conv_grad.py's sum of
      matrix products; an experiment, see docs/reports/cpu_benchmarks/report.md).
  """
  stage_sizes: Sequence[int]
  block: str = 'bottleneck'
  width: int = 64
  norm: str = 'batch'
  groups: int = 32
  variant: str = 'v1.5'
  small_input_stem: bool = False
  zero_init_residual: bool = False
  bn_momentum: float = 0.9  # flax convention: torch momentum 0.1
  norm_epsilon: float = 1e-5
  dtype: Any = jnp.float32
  materialize_conv_inputs: bool | None = None
  conv_weight_grad: str = 'xla'

  def feature_dim(self) -> int:
    """Size of h: 2048 for ResNet-50 and 512 for ResNet-18 at width 64."""
    _check_choice('block', self.block, BLOCKS)
    return self.width * 2 ** (len(self.stage_sizes) - 1) * _EXPANSION[self.block]

  @nn.compact
  def __call__(self, x, train: bool):
    _check_choice('block', self.block, BLOCKS)
    _check_choice('norm', self.norm, NORMS)
    _check_choice('variant', self.variant, VARIANTS)
    conv = functools.partial(WSConv if self.norm == 'group' else Conv, use_bias=False,
                             dtype=self.dtype, kernel_init=conv_kernel_init)
    if self.norm != 'group':
      materialize_inputs = self.materialize_conv_inputs
      if materialize_inputs is None:
        materialize_inputs = jax.default_backend() == 'cpu'
      conv = functools.partial(conv, materialize_input=materialize_inputs,
                               weight_grad=self.conv_weight_grad)
    norm = functools.partial(_make_norm, kind=self.norm, train=train,
                             groups=self.groups, momentum=self.bn_momentum,
                             epsilon=self.norm_epsilon, dtype=self.dtype)
    block_cls = BasicBlock if self.block == 'basic' else BottleneckBlock

    x = jnp.asarray(x, self.dtype)
    if self.small_input_stem:
      x = conv(self.width, (3, 3), padding=_pad(3), name='stem_conv')(x)
      x = nn.relu(norm(self.width, name='stem_norm')(x))
    else:
      x = conv(self.width, (7, 7), (2, 2), padding=_pad(7), name='stem_conv')(x)
      x = nn.relu(norm(self.width, name='stem_norm')(x))
      # Pads with -inf, like torch's MaxPool2d(3, 2, padding=1).
      x = nn.max_pool(x, (3, 3), strides=(2, 2), padding=_pad(3))

    for i, num_blocks in enumerate(self.stage_sizes):
      for j in range(num_blocks):
        x = block_cls(features=self.width * 2 ** i,
                      strides=2 if i > 0 and j == 0 else 1,
                      conv=conv, norm=norm, variant=self.variant,
                      zero_init_residual=self.zero_init_residual,
                      name=f'stage{i + 1}_block{j + 1}')(x)
    return jnp.mean(x, axis=(1, 2))


def make_resnet(name: str, /, **kwargs) -> ResNet:
  """ResNet by name ('resnet18' | 'resnet34' | 'resnet50').

  kwargs go to ResNet; a `stage_sizes` there overrides the named depth, which
  keeps the block type of `name` for tiny CPU configs (e.g. stage_sizes=(1, 1)).
  `name` is positional-only so that a flax module `name=` can pass through.
  """
  if name not in ARCHITECTURES:
    raise ValueError(f'Unknown ResNet name {name!r}; expected one of {tuple(ARCHITECTURES)}.')
  stage_sizes, block = ARCHITECTURES[name]
  return ResNet(**{'stage_sizes': stage_sizes, 'block': block, **kwargs})
