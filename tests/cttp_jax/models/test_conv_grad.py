"""conv_grad.conv: XLA's forward and input gradient, the weight gradient as matrix products."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cttp_jax.models import conv_grad
from cttp_jax.models import resnet


def numpy_weight_grad(x, g, k, stride, pad):
  """dW[i, j, c, o] = sum_{n,h,w} x_pad[n, s*h+i, s*w+j, c] g[n, h, w, o], written out."""
  xp = np.pad(x, ((0, 0), (pad, pad), (pad, pad), (0, 0)))
  n, ho, wo, cout = g.shape
  dw = np.zeros((k, k, x.shape[-1], cout), np.float64)
  for i in range(k):
    for j in range(k):
      window = xp[:, i:i + stride * (ho - 1) + 1:stride, j:j + stride * (wo - 1) + 1:stride]
      dw[i, j] = np.einsum("nhwc,nhwo->co", window, g)
  return dw


@pytest.mark.parametrize("k,stride", [(3, 1), (3, 2), (1, 2), (7, 2)])
def test_gradients_match_numpy_and_xla(k, stride):
  rng = np.random.default_rng(k * 10 + stride)
  x = rng.normal(size=(2, 9, 8, 3)).astype(np.float32)
  w = rng.normal(size=(k, k, 3, 4)).astype(np.float32)
  pad = ((k // 2, k // 2), (k // 2, k // 2))
  ours = lambda x, w: conv_grad.conv(x, w, (stride, stride), pad)
  xla = lambda x, w: jax.lax.conv_general_dilated(x, w, (stride, stride), pad,
                                                  dimension_numbers=("NHWC", "HWIO", "NHWC"))
  np.testing.assert_allclose(ours(x, w), xla(x, w), rtol=1e-6, atol=1e-6)
  g = rng.normal(size=np.shape(xla(x, w))).astype(np.float32)
  loss = lambda f: lambda x, w: jnp.sum(f(x, w) * g)
  dx, dw = jax.grad(loss(ours), argnums=(0, 1))(x, w)
  dx_ref, _ = jax.grad(loss(xla), argnums=(0, 1))(x, w)
  np.testing.assert_allclose(dw, numpy_weight_grad(x, g, k, stride, k // 2), rtol=1e-4, atol=1e-4)
  np.testing.assert_allclose(dx, dx_ref, rtol=1e-5, atol=1e-5)


def test_unknown_weight_grad_is_named():
  net = resnet.make_resnet("resnet18", width=4, stage_sizes=(1,), conv_weight_grad="fft")
  with pytest.raises(ValueError, match="conv_weight_grad"):
    net.init(jax.random.key(0), jnp.zeros((1, 8, 8, 3)), train=False)
