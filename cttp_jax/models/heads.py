"""MLP heads on top of the encoder feature h."""

from typing import Any, Callable, Sequence

import flax.linen as nn
import jax.numpy as jnp

# torch.nn.Linear's default kernel init, kaiming_uniform_(a=sqrt(5)), is
# U(-1/sqrt(fan_in), 1/sqrt(fan_in)), i.e. variance 1 / (3 fan_in). Used so the
# head starts like the authors' PyTorch one.
torch_linear_init = nn.initializers.variance_scaling(1.0 / 3.0, 'fan_in', 'uniform')


class ProjectionHead(nn.Module):
  """h -> z: Dense, ReLU, Dense; the authors use 2048 -> 2048 -> 64, no biases."""
  hidden_dim: int = 2048
  out_dim: int = 64
  use_bias: bool = False
  dtype: Any = jnp.float32
  kernel_init: Callable = torch_linear_init

  @nn.compact
  def __call__(self, h):
    dense = lambda features, name: nn.Dense(
        features, use_bias=self.use_bias, dtype=self.dtype,
        param_dtype=jnp.float32, kernel_init=self.kernel_init, name=name)
    x = nn.relu(dense(self.hidden_dim, 'dense1')(h))
    return dense(self.out_dim, 'dense2')(x)


class MLPHead(nn.Module):
  """Dense+ReLU stack then a linear output, biases on (e.g. the pose head
  2048 -> 256 -> 256 -> 3)."""
  hidden_dims: Sequence[int]
  out_dim: int
  dtype: Any = jnp.float32
  kernel_init: Callable = torch_linear_init

  @nn.compact
  def __call__(self, h):
    x = h
    for i, features in enumerate(self.hidden_dims):
      x = nn.relu(nn.Dense(features, dtype=self.dtype, param_dtype=jnp.float32,
                           kernel_init=self.kernel_init, name=f'hidden{i + 1}')(x))
    return nn.Dense(self.out_dim, dtype=self.dtype, param_dtype=jnp.float32,
                    kernel_init=self.kernel_init, name='output')(x)
