"""A convolution whose weight gradient is a sum of matrix products (an experiment).

XLA CPU computes a conv's weight gradient as another convolution with the
batch and feature dimensions swapped, and copies (transposes) activations and
output gradients into that layout first; on the demo model those transposes
take about a fifth of the step (docs/reports/cpu_benchmarks/report.md, "Where the
remaining gap is"). Written out, the weight gradient of a k x k conv with stride s is

  dW[i, j] = sum over n, h, w of  x_pad[n, s*h + i, s*w + j, :]^T  g[n, h, w, :]

k*k matrix products that contract the batch and spatial dimensions of NHWC
tensors in place: no layout change. `conv` below uses them for dW under a
custom VJP and keeps XLA's own input gradient. The values equal XLA's
gradients to float rounding (tests/cttp_jax/models/test_conv_grad.py); whether it is faster is
measured by benchmarks/train_step.py's `jax-dotwgrad` variant.
"""

from __future__ import annotations

import functools
from typing import Sequence

import jax
import jax.numpy as jnp

_DIMS = ("NHWC", "HWIO", "NHWC")


def _explicit_padding(padding, kernel_shape: Sequence[int]) -> tuple[tuple[int, int], ...]:
  if isinstance(padding, str):
    if padding.upper() != "VALID":
      raise ValueError(f"conv_grad supports 'VALID' or explicit padding, got {padding!r}")
    return ((0, 0), (0, 0))
  return tuple((int(lo), int(hi)) for lo, hi in padding)


def _xla_conv(x, kernel, strides, padding):
  return jax.lax.conv_general_dilated(x, kernel, window_strides=strides, padding=padding,
                                      dimension_numbers=_DIMS)


def weight_grad(x, g, kernel_shape: Sequence[int], strides: Sequence[int], padding):
  """dW (HWIO) of `_xla_conv` at input x (NHWC) for output gradient g (NHWC)."""
  kh, kw = kernel_shape[:2]
  sh, sw = strides
  (p0, p1), (q0, q1) = _explicit_padding(padding, kernel_shape)
  xp = jnp.pad(x, ((0, 0), (p0, p1), (q0, q1), (0, 0)))
  n, ho, wo, _ = g.shape
  rows = []
  for i in range(kh):
    cols = []
    for j in range(kw):
      window = jax.lax.slice(xp, (0, i, j, 0),
                             (n, i + sh * (ho - 1) + 1, j + sw * (wo - 1) + 1, xp.shape[3]),
                             (1, sh, sw, 1))
      cols.append(jax.lax.dot_general(window, g, (((0, 1, 2), (0, 1, 2)), ((), ())),
                                      preferred_element_type=jnp.float32))
    rows.append(jnp.stack(cols))
  return jnp.stack(rows).astype(g.dtype)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def conv(x, kernel, strides: tuple[int, int], padding):
  """lax.conv_general_dilated (NHWC, HWIO) with the weight gradient above."""
  return _xla_conv(x, kernel, strides, padding)


def _conv_fwd(x, kernel, strides, padding):
  return _xla_conv(x, kernel, strides, padding), (x, kernel)


def _conv_bwd(strides, padding, residuals, g):
  x, kernel = residuals
  _, input_vjp = jax.vjp(lambda x: _xla_conv(x, kernel, strides, padding), x)
  (dx,) = input_vjp(g)
  return dx, weight_grad(x, g, kernel.shape, strides, padding).astype(kernel.dtype)


conv.defvjp(_conv_fwd, _conv_bwd)
