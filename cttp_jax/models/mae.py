"""Masked-autoencoder pieces of T3's MAE pretraining (He et al. 2022, as T3 uses them).

    noise = jax.random.uniform(rng, (B, L))
    ids_keep, mask, ids_restore = random_masking(noise, 0.4)
    tokens = t3_model.apply(v, x, 'bubble', ids_keep=ids_keep, method=T3Model.tokens)
    pred = MAEDecoder(...).apply(d, tokens, ids_restore, grid, p * p * 3)
    loss = norm_pix_loss(pred, patchify(x, p), mask)

Patches are row-major over the grid with pixels (row, col, channel) inside a
patch, the order of the stem's patch conv. MAEDecoder params:
{embed, mask_token, block{i}, decoder_norm, pred}.
"""

from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from cttp_jax.models import t3


# ---- patches and masking: pure functions ----

def patchify(images, p: int):
  """[B, H, W, C] -> [B, (H/p)*(W/p), p*p*C].

  Patches row-major over the grid (the order of the patch conv's flattened
  output); pixels within a patch ordered (row, col, channel), as MAE's
  'nchpwq->nhwpqc'.
  """
  b, hh, ww, c = images.shape
  if hh % p or ww % p:
    raise ValueError(f'Image size {(hh, ww)} is not divisible by patch size {p}.')
  h, w = hh // p, ww // p
  x = images.reshape(b, h, p, w, p, c).transpose(0, 1, 3, 2, 4, 5)
  return x.reshape(b, h * w, p * p * c)


def unpatchify(patches, p: int, grid: tuple[int, int] | None = None):
  """Inverse of `patchify`; `grid` = (H/p, W/p), square if None."""
  b, length, dim = patches.shape
  if grid is None:
    side = int(round(length ** 0.5))
    grid = (side, side)
  h, w = grid
  c = dim // (p * p)
  if h * w != length or c * p * p != dim:
    raise ValueError(f'Cannot unpatchify {patches.shape} with patch {p}, grid {grid}.')
  x = patches.reshape(b, h, w, p, p, c).transpose(0, 1, 3, 2, 4, 5)
  return x.reshape(b, h * p, w * p, c)


def num_kept(length: int, mask_ratio: float) -> int:
  """MAE's len_keep = int(L * (1 - ratio)); the 1e-9 only absorbs float error
  (e.g. 10 * (1 - 0.3) = 6.9999...), it never rounds a real fraction up."""
  if not 0.0 <= mask_ratio < 1.0:
    raise ValueError(f'mask_ratio must be in [0, 1), got {mask_ratio}.')
  return int(length * (1.0 - mask_ratio) + 1e-9)


def random_masking(noise, mask_ratio: float):
  """MAE per-example random masking from uniform `noise` [B, L].

  Patches with the smallest noise are kept. Returns
    ids_keep    [B, len_keep]  patch indices the encoder sees, in shuffled order;
    mask        [B, L]         1 = masked (hidden), 0 = kept, in patch order;
    ids_restore [B, L]         argsort of the shuffle: gathering a shuffled
                               sequence (kept then masked) with it restores
                               patch order.
  """
  length = noise.shape[1]
  len_keep = num_kept(length, mask_ratio)
  # Stable sort so a tie (impossible with continuous noise) is still deterministic.
  ids_shuffle = jnp.argsort(noise, axis=1, stable=True)
  ids_restore = jnp.argsort(ids_shuffle, axis=1, stable=True)
  ids_keep = ids_shuffle[:, :len_keep]
  mask = (jnp.arange(length) >= len_keep).astype(jnp.float32)
  mask = jnp.take_along_axis(jnp.broadcast_to(mask, noise.shape), ids_restore, axis=1)
  return ids_keep, mask, ids_restore


def norm_pix_loss(pred, target, mask, eps: float = 1e-6):
  """MAE's norm-pix loss: MSE against per-patch normalised pixels, masked patches only.

  pred, target: [B, L, P] (target = patchify(images)); mask: [B, L], 1 = masked.
  Each target patch is standardised by its own mean and variance; the variance
  is unbiased (ddof=1) because MAE's torch `.var()` is.
  """
  pred = pred.astype(jnp.float32)
  target = target.astype(jnp.float32)
  mean = target.mean(axis=-1, keepdims=True)
  var = target.var(axis=-1, keepdims=True, ddof=1)
  target = (target - mean) / jnp.sqrt(var + eps)
  per_patch = jnp.mean((pred - target) ** 2, axis=-1)
  return jnp.sum(per_patch * mask) / jnp.maximum(jnp.sum(mask), 1.0)


# ---- decoder ----

class MAEDecoder(nn.Module):
  """MAE decoder: trunk tokens -> per-patch pixel predictions [B, L, patch_dim].

  Visible tokens are projected to `dim`, mask tokens appended, the sequence
  unshuffled with ids_restore, a fixed sincos position embedding added (the cls
  token gets none, as MAE's zero cls position), then blocks, LayerNorm and a
  linear pixel head. The cls output is dropped.
  """
  dim: int = 512
  depth: int = 8
  num_heads: int = 16
  mlp_ratio: float = 4.0
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, tokens, ids_restore, grid: tuple[int, int], patch_dim: int):
    b, length = ids_restore.shape
    x = nn.Dense(self.dim, dtype=self.dtype, kernel_init=t3.dense_init, name='embed')(tokens)
    cls, visible = x[:, :1], x[:, 1:]
    mask_token = self.param('mask_token', t3.token_init, (1, 1, self.dim)).astype(x.dtype)
    hidden = jnp.broadcast_to(mask_token, (b, length - visible.shape[1], self.dim))
    patches = jnp.concatenate([visible, hidden], axis=1)
    patches = jnp.take_along_axis(patches, ids_restore[..., None], axis=1)
    patches = patches + t3.posemb_sincos_2d(*grid, self.dim).astype(x.dtype)
    x = jnp.concatenate([cls, patches], axis=1)
    x = t3.transformer_blocks(x, self.depth, self.num_heads, self.mlp_ratio, self.dtype)
    x = nn.LayerNorm(epsilon=1e-6, dtype=self.dtype, name='decoder_norm')(x)
    return nn.Dense(patch_dim, dtype=self.dtype, kernel_init=t3.dense_init, name='pred')(x[:, 1:])
