"""Contrastive losses between paired sensor embeddings; pure jnp functions.

Shapes: pairwise losses take z_a, z_b of shape [N, D]; the multi-sensor ones
take z of shape [N, K, D] (example n seen by K sensors). All similarities are
cosine similarities divided by the temperature, computed in float32 whatever
the input dtype, since bf16 logits lose the small differences that matter in
a softmax over a batch.
"""

import jax
import jax.numpy as jnp

# Added to the logits of excluded entries (self-similarity). Finite, so that
# masked entries contribute exp(-1e9) = 0 and never produce inf - inf or 0 * inf.
_MASK = -1e9

LOSSES = ('nt_xent', 'clip_infonce')
# Not contrastive: the head's outputs read as tool logits (the supervised upper bounds).
SUPERVISED = 'tool_cross_entropy'


def l2_normalize(x, axis: int = -1, eps: float = 1e-12):
  """x / max(||x||, eps) in float32 (torch F.normalize); finite gradient at 0."""
  x = jnp.asarray(x, jnp.float32)
  sq = jnp.sum(x * x, axis=axis, keepdims=True)
  return x * jax.lax.rsqrt(jnp.maximum(sq, eps * eps))


def _check_multi(z):
  if z.ndim != 3 or z.shape[1] < 2:
    raise ValueError(f'Expected z of shape [N, K>=2, D], got {z.shape}.')


def nt_xent(z_a, z_b, temperature):
  """SimCLR NT-Xent over the 2N embeddings of N pairs.

  Row i's positive is its partner; the other 2N-2 embeddings, from both
  sensors, are its negatives. Mean over the 2N rows.
  """
  n = z_a.shape[0]
  z = l2_normalize(jnp.concatenate([z_a, z_b], axis=0))
  logits = z @ z.T / jnp.asarray(temperature, jnp.float32)
  logits = logits + _MASK * jnp.eye(2 * n, dtype=jnp.float32)
  log_p = jax.nn.log_softmax(logits, axis=-1)
  partner = jnp.concatenate([jnp.arange(n, 2 * n), jnp.arange(n)])
  return -jnp.mean(log_p[jnp.arange(2 * n), partner])


def clip_infonce(z_a, z_b, temperature):
  """Symmetric CLIP InfoNCE: cross-sensor negatives only, mean of a->b and b->a."""
  logits = l2_normalize(z_a) @ l2_normalize(z_b).T / jnp.asarray(temperature, jnp.float32)
  diag = jnp.arange(z_a.shape[0])
  a_to_b = -jnp.mean(jax.nn.log_softmax(logits, axis=1)[diag, diag])
  b_to_a = -jnp.mean(jax.nn.log_softmax(logits, axis=0)[diag, diag])
  return 0.5 * (a_to_b + b_to_a)


def multi_sensor_nt_xent(z, temperature):
  """NT-Xent for K >= 2 sensors; equals `nt_xent` for K = 2.

  Anchors are all N*K embeddings. For anchor a and each of its K-1 positives p
  (same example, other sensor): -log(exp(s_ap) / sum_{j != a} exp(s_aj)).
  Averaged over the positives, then over the anchors.
  """
  _check_multi(z)
  n, k, _ = z.shape
  flat = l2_normalize(z.reshape(n * k, -1))  # row n*K + k
  eye = jnp.eye(n * k, dtype=jnp.float32)
  logits = flat @ flat.T / jnp.asarray(temperature, jnp.float32) + _MASK * eye
  log_p = jax.nn.log_softmax(logits, axis=-1)
  example = jnp.repeat(jnp.arange(n), k)
  positive = (example[:, None] == example[None, :]).astype(jnp.float32) - eye
  return -jnp.mean(jnp.sum(log_p * positive, axis=-1) / (k - 1))


def multi_sensor_clip_infonce(z, temperature):
  """Mean over ordered sensor pairs (k, l), k != l, of the cross-entropy of
  the rows of z[:, k] @ z[:, l].T / t; equals `clip_infonce` for K = 2."""
  _check_multi(z)
  n, k, _ = z.shape
  zn = l2_normalize(z)
  logits = jnp.einsum('nkd,mld->klnm', zn, zn) / jnp.asarray(temperature, jnp.float32)
  log_p = jax.nn.log_softmax(logits, axis=-1)  # over the sensor-l candidates m
  ce = -jnp.mean(jnp.diagonal(log_p, axis1=2, axis2=3), axis=-1)  # [K, K]
  off_diagonal = 1.0 - jnp.eye(k, dtype=jnp.float32)
  return jnp.sum(ce * off_diagonal) / (k * (k - 1))


def contrastive_loss(name: str, z, temperature):
  """Dispatch by config name; z is [N, K, D]."""
  if name == 'nt_xent':
    return multi_sensor_nt_xent(z, temperature)
  if name == 'clip_infonce':
    return multi_sensor_clip_infonce(z, temperature)
  raise ValueError(f'Unknown contrastive loss {name!r}; expected one of {LOSSES}.')


def tool_cross_entropy(logits, labels, sensor_weights):
  """Mean softmax cross-entropy of [N, K, C] logits against [N] integer labels,
  over the sensors k whose weight (a [K] vector of 0/1) is 1."""
  _check_multi(logits)
  per = -jnp.take_along_axis(jax.nn.log_softmax(logits, axis=-1),
                             labels[:, None, None].astype(jnp.int32), axis=-1)[..., 0]
  w = jnp.asarray(sensor_weights, logits.dtype)
  return jnp.sum(per.mean(axis=0) * w) / jnp.sum(w)


def similarity_stats(z):
  """Mean cosine similarity of positives (same example, other sensor) and of
  negatives (other examples, any sensor) for z of shape [N, K, D]."""
  _check_multi(z)
  n, k, _ = z.shape
  flat = l2_normalize(z.reshape(n * k, -1))
  cos = flat @ flat.T
  example = jnp.repeat(jnp.arange(n), k)
  same = example[:, None] == example[None, :]
  positive = same & ~jnp.eye(n * k, dtype=bool)
  negative = ~same
  mean_where = lambda m: jnp.sum(jnp.where(m, cos, 0.0)) / jnp.maximum(jnp.sum(m), 1)
  return {'positive_cosine': mean_where(positive), 'negative_cosine': mean_where(negative)}
