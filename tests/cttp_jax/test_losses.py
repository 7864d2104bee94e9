"""Losses against plain-numpy references written out with explicit loops."""

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cttp_jax import losses

# Jitted once per shape: on CPU one XLA compile is much faster than compiling
# every eager op of a loss.
nt_xent = jax.jit(losses.nt_xent)
clip_infonce = jax.jit(losses.clip_infonce)
multi_sensor_nt_xent = jax.jit(losses.multi_sensor_nt_xent)
multi_sensor_clip_infonce = jax.jit(losses.multi_sensor_clip_infonce)
contrastive_loss = jax.jit(losses.contrastive_loss, static_argnums=0)
similarity_stats = jax.jit(losses.similarity_stats)


# ---- Plain numpy references (float64, loops; independent of cttp_jax) ----

def _unit(x):
  x = np.asarray(x, np.float64)
  return x / np.linalg.norm(x, axis=-1, keepdims=True)


def ref_nt_xent(z_a, z_b, t):
  z = _unit(np.concatenate([z_a, z_b], axis=0))
  two_n = len(z)
  n = two_n // 2
  total = 0.0
  for i in range(two_n):
    partner = (i + n) % two_n
    denominator = sum(np.exp(z[i] @ z[j] / t) for j in range(two_n) if j != i)
    total += -np.log(np.exp(z[i] @ z[partner] / t) / denominator)
  return total / two_n


def ref_clip_infonce(z_a, z_b, t):
  a, b = _unit(z_a), _unit(z_b)
  n = len(a)
  a_to_b = b_to_a = 0.0
  for i in range(n):
    a_to_b += -np.log(np.exp(a[i] @ b[i] / t) / sum(np.exp(a[i] @ b[j] / t) for j in range(n)))
    b_to_a += -np.log(np.exp(b[i] @ a[i] / t) / sum(np.exp(b[i] @ a[j] / t) for j in range(n)))
  return 0.5 * (a_to_b / n + b_to_a / n)


def ref_multi_nt_xent(z, t):
  z = _unit(z)
  n, k, _ = z.shape
  anchors = []
  for i, p in itertools.product(range(n), range(k)):
    denominator = sum(np.exp(z[i, p] @ z[j, q] / t)
                      for j in range(n) for q in range(k) if (j, q) != (i, p))
    per_positive = [-np.log(np.exp(z[i, p] @ z[i, q] / t) / denominator)
                    for q in range(k) if q != p]
    anchors.append(np.mean(per_positive))
  return np.mean(anchors)


def ref_multi_clip(z, t):
  z = _unit(z)
  n, k, _ = z.shape
  pair_losses = []
  for p, q in itertools.product(range(k), range(k)):
    if p == q:
      continue
    rows = [-np.log(np.exp(z[i, p] @ z[i, q] / t) /
                    sum(np.exp(z[i, p] @ z[j, q] / t) for j in range(n)))
            for i in range(n)]
    pair_losses.append(np.mean(rows))
  return np.mean(pair_losses)


def ref_similarity_stats(z):
  z = _unit(z)
  n, k, _ = z.shape
  pos, neg = [], []
  for i, p, j, q in itertools.product(range(n), range(k), range(n), range(k)):
    if i == j and p != q:
      pos.append(z[i, p] @ z[j, q])
    elif i != j:
      neg.append(z[i, p] @ z[j, q])
  return np.mean(pos), np.mean(neg)


def _random(shape, seed):
  return np.random.default_rng(seed).normal(size=shape).astype(np.float32)


# ---- Tests ----

PAIR_CASES = [(1, 3, 0.5), (4, 8, 0.5), (7, 5, 0.1), (16, 3, 1.0), (5, 16, 0.05)]


@pytest.mark.parametrize('n,d,t', PAIR_CASES)
def test_pairwise_losses_match_numpy(n, d, t):
  z_a, z_b = _random((n, d), n), _random((n, d), n + 100)
  np.testing.assert_allclose(nt_xent(z_a, z_b, t), ref_nt_xent(z_a, z_b, t), rtol=2e-5)
  np.testing.assert_allclose(clip_infonce(z_a, z_b, t), ref_clip_infonce(z_a, z_b, t),
                             rtol=2e-5, atol=1e-6)


@pytest.mark.parametrize('n,k,d,t', [(1, 2, 3, 0.5), (4, 2, 6, 0.2), (3, 3, 4, 0.5),
                                     (5, 4, 3, 1.0), (2, 5, 8, 0.1)])
def test_multi_sensor_losses_match_numpy(n, k, d, t):
  z = _random((n, k, d), 10 * n + k)
  np.testing.assert_allclose(multi_sensor_nt_xent(z, t), ref_multi_nt_xent(z, t), rtol=2e-5)
  np.testing.assert_allclose(multi_sensor_clip_infonce(z, t), ref_multi_clip(z, t),
                             rtol=2e-5, atol=1e-6)


@pytest.mark.parametrize('n,d,t', PAIR_CASES)
def test_multi_sensor_reduces_to_pairwise_for_two_sensors(n, d, t):
  z_a, z_b = _random((n, d), 1), _random((n, d), 2)
  z = np.stack([z_a, z_b], axis=1)
  np.testing.assert_allclose(multi_sensor_nt_xent(z, t), nt_xent(z_a, z_b, t),
                             rtol=1e-6)
  np.testing.assert_allclose(multi_sensor_clip_infonce(z, t),
                             clip_infonce(z_a, z_b, t), rtol=1e-6)


def test_dispatcher():
  z = _random((4, 2, 3), 0)
  assert contrastive_loss('nt_xent', z, 0.5) == multi_sensor_nt_xent(z, 0.5)
  assert contrastive_loss('clip_infonce', z, 0.5) == multi_sensor_clip_infonce(z, 0.5)
  with pytest.raises(ValueError, match='infonce_v2.*nt_xent'):
    contrastive_loss('infonce_v2', z, 0.5)
  with pytest.raises(ValueError, match='K>=2'):
    multi_sensor_nt_xent(z[:, :1], 0.5)


def test_nt_xent_gradient_matches_finite_differences():
  z_a, z_b = _random((3, 4), 5).astype(np.float64), _random((3, 4), 6).astype(np.float64)
  t, eps = 0.3, 1e-6
  with jax.enable_x64(True):
    grad_a, grad_b = jax.grad(nt_xent, argnums=(0, 1))(
        jnp.asarray(z_a), jnp.asarray(z_b), t)
    for z, grad, which in [(z_a, grad_a, 0), (z_b, grad_b, 1)]:
      numeric = np.zeros_like(z)
      for idx in np.ndindex(z.shape):
        plus, minus = z.copy(), z.copy()
        plus[idx] += eps
        minus[idx] -= eps
        args_plus = (plus, z_b) if which == 0 else (z_a, plus)
        args_minus = (minus, z_b) if which == 0 else (z_a, minus)
        numeric[idx] = (ref_nt_xent(*args_plus, t) - ref_nt_xent(*args_minus, t)) / (2 * eps)
      assert grad.dtype == jnp.float64
      np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-8)


def test_invariant_to_example_order():
  z = _random((6, 3, 5), 7)
  perm = np.random.default_rng(0).permutation(6)
  for name in losses.LOSSES:
    np.testing.assert_allclose(contrastive_loss(name, z[perm], 0.5),
                               contrastive_loss(name, z, 0.5), rtol=1e-6)
  z_a, z_b = z[:, 0], z[:, 1]
  np.testing.assert_allclose(nt_xent(z_a[perm], z_b[perm], 0.5),
                             nt_xent(z_a, z_b, 0.5), rtol=1e-6)
  # Swapping the two sensors changes nothing either: both losses are symmetric.
  np.testing.assert_allclose(clip_infonce(z_b, z_a, 0.5),
                             clip_infonce(z_a, z_b, 0.5), rtol=1e-6)


def test_perfect_alignment_closed_form_at_low_temperature():
  # N orthonormal examples, identical across sensors: each row's partner has
  # cosine 1 and its 2N-2 negatives cosine 0. exp(1/t) = e^100 must not overflow.
  n, t = 4, 0.01
  z = np.eye(n, dtype=np.float32)
  expected = -np.log(np.exp(1 / t) / (np.exp(1 / t) + 2 * n - 2))
  loss = nt_xent(z, z, t)
  assert np.isfinite(loss)
  np.testing.assert_allclose(loss, expected, atol=1e-6)


def test_bf16_inputs_give_finite_float32_loss():
  z = _random((8, 2, 16), 3)
  z_bf16 = jnp.asarray(z, jnp.bfloat16)
  for name in losses.LOSSES:
    loss = contrastive_loss(name, z_bf16, 0.05)
    assert loss.dtype == jnp.float32 and np.isfinite(loss)
    np.testing.assert_allclose(loss, contrastive_loss(name, z, 0.05), rtol=0.05)
  for fn in (nt_xent, clip_infonce):
    loss = fn(z_bf16[:, 0], z_bf16[:, 1], 0.5)
    assert loss.dtype == jnp.float32 and np.isfinite(loss)


def test_zero_embedding_has_finite_gradient():
  z = _random((3, 2, 4), 4)
  z[0, 0] = 0.0
  grad = jax.grad(multi_sensor_nt_xent)(jnp.asarray(z), 0.5)
  assert np.all(np.isfinite(grad))


def test_similarity_stats_match_numpy():
  z = _random((5, 3, 4), 9)
  stats = similarity_stats(z)
  pos, neg = ref_similarity_stats(z)
  np.testing.assert_allclose(stats['positive_cosine'], pos, rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(stats['negative_cosine'], neg, rtol=1e-5, atol=1e-6)
  same = np.repeat(_random((4, 1, 3), 1), 2, axis=1)
  np.testing.assert_allclose(similarity_stats(same)['positive_cosine'], 1.0, rtol=1e-6)


def _numpy_tool_cross_entropy(logits, labels, weights):
  """Written out: per sensor, the mean over examples of -log softmax[label]."""
  n, k, _ = logits.shape
  per_sensor = []
  for j in range(k):
    total = 0.0
    for i in range(n):
      row = logits[i, j].astype(np.float64)
      log_z = np.log(np.sum(np.exp(row - row.max()))) + row.max()
      total += log_z - row[labels[i]]
    per_sensor.append(total / n)
  w = np.asarray(weights, np.float64)
  return float(np.sum(np.asarray(per_sensor) * w) / w.sum())


@pytest.mark.parametrize("weights", [(1.0, 1.0), (1.0, 0.0), (0.0, 1.0)])
def test_tool_cross_entropy_matches_numpy(weights):
  rng = np.random.default_rng(0)
  logits = rng.normal(size=(7, 2, 12)).astype(np.float32) * 3
  labels = rng.integers(0, 12, size=7)
  got = losses.tool_cross_entropy(jnp.asarray(logits), jnp.asarray(labels), weights)
  np.testing.assert_allclose(float(got), _numpy_tool_cross_entropy(logits, labels, weights),
                             rtol=1e-5)


def test_tool_cross_entropy_ignores_unweighted_sensor():
  rng = np.random.default_rng(1)
  logits = rng.normal(size=(5, 2, 12)).astype(np.float32)
  labels = jnp.asarray(rng.integers(0, 12, size=5))
  grad = jax.grad(lambda x: losses.tool_cross_entropy(x, labels, (1.0, 0.0)))(jnp.asarray(logits))
  assert np.all(np.asarray(grad[:, 1]) == 0) and np.any(np.asarray(grad[:, 0]) != 0)


# ---- The sigmoid loss, negative subsampling, learnable temperature ----

def ref_multi_sigmoid(z, t, b, keep=None):
  """SigLIP written out: each (anchor of sensor p, candidate of sensor q) pair is a
  binary problem; a negative term counts only where keep[p, q, i, j]."""
  z = _unit(z)
  n, k, _ = z.shape
  per_pair = []
  for p, q in itertools.product(range(k), range(k)):
    if p == q:
      continue
    total = 0.0
    for i, j in itertools.product(range(n), range(n)):
      if i != j and keep is not None and not keep[p, q, i, j]:
        continue
      label = 1.0 if i == j else -1.0
      total += np.log1p(np.exp(-label * (z[i, p] @ z[j, q] / t + b)))
    per_pair.append(total / n)
  return np.mean(per_pair)


def ref_masked_nt_xent(z, t, keep):
  """ref_multi_nt_xent with the denominator over the positives and the kept negatives."""
  z = _unit(z)
  n, k, _ = z.shape
  anchors = []
  for i, p in itertools.product(range(n), range(k)):
    denominator = sum(np.exp(z[i, p] @ z[j, q] / t) for j in range(n) for q in range(k)
                      if (j, q) != (i, p) and (j == i or keep[i * k + p, j * k + q]))
    anchors.append(np.mean([-np.log(np.exp(z[i, p] @ z[i, q] / t) / denominator)
                            for q in range(k) if q != p]))
  return np.mean(anchors)


def ref_masked_clip(z, t, keep):
  z = _unit(z)
  n, k, _ = z.shape
  pair_losses = []
  for p, q in itertools.product(range(k), range(k)):
    if p == q:
      continue
    rows = [-np.log(np.exp(z[i, p] @ z[i, q] / t) /
                    sum(np.exp(z[i, p] @ z[j, q] / t) for j in range(n) if j == i or keep[p, q, i, j]))
            for i in range(n)]
    pair_losses.append(np.mean(rows))
  return np.mean(pair_losses)


def _ref_loss(name, z, t, b=0.0, keep=None):
  if name == 'nt_xent':
    return ref_multi_nt_xent(z, t) if keep is None else ref_masked_nt_xent(z, t, keep)
  if name == 'clip_infonce':
    return ref_multi_clip(z, t) if keep is None else ref_masked_clip(z, t, keep)
  return ref_multi_sigmoid(z, t, b, keep)


subsampled_loss = jax.jit(losses.contrastive_loss, static_argnums=0,
                          static_argnames='num_negatives')


@pytest.mark.parametrize('n,k,d,t,b', [(1, 2, 3, 0.5, 0.0), (4, 2, 6, 0.1, -10.0),
                                       (3, 3, 4, 0.2, -2.0), (6, 2, 5, 1.0, 1.5)])
def test_sigmoid_loss_matches_numpy(n, k, d, t, b):
  z = _random((n, k, d), 3 * n + k)
  np.testing.assert_allclose(subsampled_loss('sigmoid', z, t, bias=b),
                             ref_multi_sigmoid(z, t, b), rtol=2e-5, atol=1e-6)


@pytest.mark.parametrize('name', losses.LOSSES)
@pytest.mark.parametrize('n,k,num', [(5, 2, 3), (4, 3, 1), (6, 2, 4)])
def test_subsampled_losses_match_numpy_with_the_same_mask(name, n, k, num):
  z = _random((n, k, 4), n + k + num)
  rng = jax.random.key(n * 10 + num)
  keep = np.asarray(losses.negatives_kept(name, rng, n, k, num))
  got = subsampled_loss(name, z, 0.3, bias=-1.0, num_negatives=num, rng=rng)
  np.testing.assert_allclose(got, _ref_loss(name, z, 0.3, -1.0, keep), rtol=2e-5, atol=1e-6)
  # And it is not the full loss: fewer negatives change it.
  assert abs(float(got) - _ref_loss(name, z, 0.3, -1.0)) > 1e-4


@pytest.mark.parametrize('name', losses.LOSSES)
def test_all_negatives_is_the_full_loss(name):
  n, k = 5, 2
  z = _random((n, k, 4), 11)
  every = losses.available_negatives(name, n, k)
  assert every == {'nt_xent': 8, 'clip_infonce': 4, 'sigmoid': 4}[name]
  got = subsampled_loss(name, z, 0.5, bias=-1.0, num_negatives=every, rng=jax.random.key(0))
  np.testing.assert_allclose(got, _ref_loss(name, z, 0.5, -1.0), rtol=2e-5, atol=1e-6)


def test_mask_draws_k_negatives_uniformly_and_never_a_positive():
  n, k, num = 4, 2, 2
  keeps = np.asarray(jax.vmap(lambda key: losses.negatives_kept('nt_xent', key, n, k, num))(
      jax.random.split(jax.random.key(0), 3000)))
  example = np.repeat(np.arange(n), k)
  same = example[:, None] == example[None, :]
  assert np.all(keeps.sum(axis=-1) == num)  # Exactly k per anchor, every draw.
  assert not np.any(keeps[:, same])  # Never self nor a positive.
  # Each of the 6 negatives of an anchor is drawn with probability 2/6.
  np.testing.assert_allclose(keeps.mean(axis=0)[~same], num / 6, atol=0.04)
  cross = np.asarray(losses.negatives_kept('clip_infonce', jax.random.key(1), 5, 2, 3))
  assert cross.shape == (2, 2, 5, 5) and np.all(cross.sum(-1) == 3)
  assert not np.any(cross[..., np.arange(5), np.arange(5)])


def test_num_negatives_is_checked():
  with pytest.raises(ValueError, match='num_negatives is 9, but nt_xent at batch 5 has only 8'):
    losses.check_num_negatives('nt_xent', 9, 5, 2)
  with pytest.raises(ValueError, match='clip_infonce at batch 5 has only 4'):
    losses.check_num_negatives('clip_infonce', 5, 5, 2)
  with pytest.raises(ValueError, match='integer >= 0'):
    losses.check_num_negatives('sigmoid', -1, 5, 2)
  with pytest.raises(ValueError, match='needs an rng'):
    losses.contrastive_loss('nt_xent', _random((5, 2, 3), 0), 0.5, num_negatives=2)


blocked_loss = jax.jit(losses.contrastive_loss, static_argnums=0,
                       static_argnames='negative_block')


@pytest.mark.parametrize('name', losses.LOSSES)
@pytest.mark.parametrize('n,k,block', [(6, 2, 3), (8, 3, 4), (4, 2, 2)])
def test_negative_blocks_are_the_blocks_losses_averaged(name, n, k, block):
  """A batch of n in blocks of `block`: each block's own loss (the numpy reference on that
  block alone), averaged; a block of the whole batch is the full loss."""
  z = _random((n, k, 5), 7 * n + k)
  got = blocked_loss(name, z, 0.3, bias=-1.0, negative_block=block)
  per_block = [_ref_loss(name, z[s:s + block], 0.3, -1.0) for s in range(0, n, block)]
  np.testing.assert_allclose(got, np.mean(per_block), rtol=2e-5, atol=1e-6)
  assert abs(float(got) - _ref_loss(name, z, 0.3, -1.0)) > 1e-4  # Not the full loss.
  np.testing.assert_allclose(blocked_loss(name, z, 0.3, bias=-1.0, negative_block=n),
                             _ref_loss(name, z, 0.3, -1.0), rtol=2e-5, atol=1e-6)


def test_negative_block_is_checked():
  with pytest.raises(ValueError, match='negative_block is 4, but it must be >= 2 and divide the batch of 6 '):
    losses.check_negative_block(4, 6)
  with pytest.raises(ValueError, match='negative_block is 1'):
    losses.check_negative_block(1, 6)
  with pytest.raises(ValueError, match='integer >= 0'):
    losses.check_negative_block(-2, 6)
  with pytest.raises(ValueError, match='negative_block and config.loss.num_negatives cannot'):
    losses.check_negative_block(3, 6, num_negatives=2)
  losses.check_negative_block(0, 6)
  losses.check_negative_block(3, 6)


@pytest.mark.parametrize('name', losses.LOSSES)
def test_temperature_and_bias_gradients_match_numpy_finite_differences(name):
  """What a learnable temperature (and the sigmoid loss's bias) is trained by."""
  z, t, b, eps = _random((4, 2, 3), 2), 0.3, -1.0, 1e-6
  grad_t, grad_b = jax.grad(lambda t, b: losses.contrastive_loss(name, z, t, bias=b),
                            argnums=(0, 1))(t, b)
  numeric_t = (_ref_loss(name, z, t + eps, b) - _ref_loss(name, z, t - eps, b)) / (2 * eps)
  numeric_b = (_ref_loss(name, z, t, b + eps) - _ref_loss(name, z, t, b - eps)) / (2 * eps)
  np.testing.assert_allclose(grad_t, numeric_t, rtol=1e-3)
  np.testing.assert_allclose(grad_b, numeric_b, atol=1e-6 if name != 'sigmoid' else 0, rtol=1e-3)
  assert (name == 'sigmoid') == (abs(numeric_b) > 1e-3)  # Only the sigmoid loss has a bias.


# ---- Hard negatives (Robinson et al., ICLR 2021) and IFM (NeurIPS 2021) ----

def ref_hard_nt_xent(z, t, beta=0.0, tau_plus=0.0, eps=0.0, alpha=1.0):
  """Written out from the papers' formulas, per anchor and positive, in float64:
  Ng = max((-tau+ M pos + sum_j w_j neg_j) / (1 - tau+), M e^{-1/t}) with
  w_j = exp(beta s_j / t) / mean_j exp(beta s_j / t); loss -log(pos / (sum pos + Ng));
  IFM adds alpha times the same with s_pos - eps and s_neg + eps."""
  z = _unit(z)
  n, k, _ = z.shape

  def one(shift):
    anchors = []
    for i, p in itertools.product(range(n), range(k)):
      sims = {(j, q): z[i, p] @ z[j, q] for j in range(n) for q in range(k) if (j, q) != (i, p)}
      pos = {q: np.exp((sims[(i, q)] - shift) / t) for q in range(k) if q != p}
      negs = np.array([np.exp((s + shift) / t) for (j, _), s in sims.items() if j != i])
      m = len(negs)
      imp = negs ** beta
      weighted = np.sum(imp * negs) / np.mean(imp)
      terms = []
      for q, pq in pos.items():
        ng = max((-tau_plus * m * pq + weighted) / (1 - tau_plus), m * np.exp(-1 / t))
        terms.append(-np.log(pq / (sum(pos.values()) + ng)))
      anchors.append(np.mean(terms))
    return np.mean(anchors)

  return one(0.0) + (alpha * one(eps) if eps else 0.0)


@pytest.mark.parametrize('n,k,t,beta,tau_plus,eps,alpha', [
    (6, 2, 0.5, 1.0, 0.0, 0.0, 1.0), (6, 2, 0.5, 0.0, 0.1, 0.0, 1.0),
    (5, 2, 0.1, 2.0, 0.1, 0.0, 1.0), (4, 3, 0.2, 0.5, 0.05, 0.0, 1.0),
    (6, 2, 0.5, 0.0, 0.0, 0.1, 1.0), (5, 3, 0.1, 1.0, 0.1, 0.05, 0.5),
    (8, 2, 0.05, 1.0, 0.0, 0.0, 1.0)])
def test_hard_negative_and_ifm_losses_match_numpy(n, k, t, beta, tau_plus, eps, alpha):
  z = _random((n, k, 8), 3)
  got = losses.contrastive_loss('nt_xent', jnp.asarray(z), t, hard_negative_beta=beta,
                                debias_tau_plus=tau_plus, ifm_epsilon=eps, ifm_alpha=alpha)
  np.testing.assert_allclose(float(got), ref_hard_nt_xent(z, t, beta, tau_plus, eps, alpha),
                             rtol=2e-5)


def test_hard_negative_defaults_are_the_plain_loss_and_the_limits_hold():
  z = _random((6, 2, 8), 4)
  plain = float(losses.contrastive_loss('nt_xent', jnp.asarray(z), 0.5))
  np.testing.assert_allclose(plain, ref_multi_nt_xent(z, 0.5), rtol=1e-5)
  # beta = 0 through the reweighted path (a tiny tau_plus) is the plain loss to first order.
  near = float(losses.contrastive_loss('nt_xent', jnp.asarray(z), 0.5, debias_tau_plus=1e-6))
  np.testing.assert_allclose(near, plain, rtol=1e-4)
  with pytest.raises(ValueError, match='config.loss.debias_tau_plus must be in'):
    losses.contrastive_loss('nt_xent', jnp.asarray(z), 0.5, debias_tau_plus=1.0)
  with pytest.raises(ValueError, match='apply to nt_xent only'):
    losses.contrastive_loss('clip_infonce', jnp.asarray(z), 0.5, hard_negative_beta=1.0)


def test_hard_negative_loss_has_finite_gradients_at_low_temperature():
  z = jnp.asarray(_random((8, 2, 8), 5))
  grad = jax.grad(lambda z: losses.contrastive_loss(
      'nt_xent', z, 0.05, hard_negative_beta=2.0, debias_tau_plus=0.1, ifm_epsilon=0.1))(z)
  assert np.all(np.isfinite(np.asarray(grad)))


# ---- Pose-kernel negatives (conditional contrastive learning with a kernel) ----

def ref_pose_kernel_nt_xent(z, t, pose, finger, deg, mm, mix, beta=0.0):
  """Written out per anchor and positive, in float64: negative j of anchor i (any
  sensor) weighted by w_ij = mix + (1 - mix) exp(-dtheta^2 / 2 deg^2 - (dy^2 + dz^2)
  / 2 mm^2) [same finger], times exp(beta s / t); Ng = M sum_j w_j neg_j / sum_j w_j."""
  z = _unit(z)
  n, k, _ = z.shape
  terms_all = []
  for i, p in itertools.product(range(n), range(k)):
    pos = [np.exp(z[i, p] @ z[i, q] / t) for q in range(k) if q != p]
    negs, weights = [], []
    for j, q in itertools.product(range(n), range(k)):
      if j == i:
        continue
      dy, dz, dtheta = (float(a) - float(b) for a, b in zip(pose[i], pose[j]))
      near = math.exp(-dtheta ** 2 / (2 * deg ** 2) - (dy ** 2 + dz ** 2) / (2 * mm ** 2))
      s = z[i, p] @ z[j, q] / t
      negs.append(math.exp(s))
      weights.append((mix + (1 - mix) * near * (finger[i] == finger[j])) * math.exp(beta * s))
    ng = len(negs) * np.dot(weights, negs) / np.sum(weights)
    terms_all.append(np.mean([-np.log(pq / (sum(pos) + ng)) for pq in pos]))
  return np.mean(terms_all)


@pytest.mark.parametrize('n,k,t,deg,mm,mix,beta', [
    (6, 2, 0.5, 3.0, 2.0, 0.25, 0.0), (5, 3, 0.1, 6.0, 1.0, 0.0, 0.0),
    (6, 2, 0.1, 3.0, 2.0, 1.0, 0.0), (5, 2, 0.2, 3.0, 2.0, 0.25, 1.0)])
def test_pose_kernel_negatives_match_numpy(n, k, t, deg, mm, mix, beta):
  z = _random((n, k, 8), 6)
  rng = np.random.default_rng(7)
  pose = rng.uniform([-5, -5, -30], [5, 5, 30], (n, 3)).astype(np.float32)
  pose[1] = pose[0] + [0.3, -0.2, 1.0]  # A near pose, so the kernel's weights differ.
  finger = rng.integers(0, 2, n).astype(np.int32)
  finger[1] = finger[0]
  got = losses.contrastive_loss('nt_xent', jnp.asarray(z), t, pose=jnp.asarray(pose),
                                finger=jnp.asarray(finger), pose_kernel_deg=deg, pose_kernel_mm=mm,
                                pose_kernel_mix=mix, hard_negative_beta=beta)
  np.testing.assert_allclose(float(got), ref_pose_kernel_nt_xent(z, t, pose, finger, deg, mm, mix,
                                                                 beta), rtol=2e-5)
  if mix == 1.0:  # Every weight 1: the plain loss.
    np.testing.assert_allclose(float(got), ref_multi_nt_xent(z, t), rtol=2e-5)


def test_pose_kernel_needs_both_bandwidths_and_the_labels():
  z = jnp.asarray(_random((4, 2, 8), 8))
  with pytest.raises(ValueError, match='pose_kernel_deg and pose_kernel_mm are set together'):
    losses.contrastive_loss('nt_xent', z, 0.5, pose_kernel_deg=3.0)
  with pytest.raises(ValueError, match="needs the batch's pose and finger"):
    losses.contrastive_loss('nt_xent', z, 0.5, pose_kernel_deg=3.0, pose_kernel_mm=2.0)
  with pytest.raises(ValueError, match='apply to nt_xent only'):
    losses.contrastive_loss('sigmoid', z, 0.5, pose_kernel_deg=3.0, pose_kernel_mm=2.0)
