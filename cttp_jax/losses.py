"""Contrastive losses between paired sensor embeddings; pure jnp functions.

Shapes: pairwise losses take z_a, z_b of shape [N, D]; the multi-sensor ones
take z of shape [N, K, D] (example n seen by K sensors). All similarities are
cosine similarities divided by the temperature, computed in float32 whatever
the input dtype, since bf16 logits lose the small differences that matter in
a softmax over a batch.

Negative subsampling (`num_negatives` k > 0 in `contrastive_loss`): each anchor
keeps k negatives drawn uniformly, per step, from its own candidates (other
examples); its positives are always kept. A batch of 256 then trains against
the negatives of a smaller batch while BatchNorm and the steps stay those of
256. k = all is the full loss exactly.

Negative blocks (`negative_block` B > 0): each anchor's negatives are the other
examples of its own block of B consecutive examples only, so a batch of N made of
N/B batches of B trains each anchor against exactly the negatives batch B gives it
(their number and their make-up, e.g. a pose-grouped batch's share of same-pose
negatives), while BatchNorm and the steps stay those of N. B = N is the full loss.
"""

import jax
import jax.numpy as jnp
import numpy as np

# Added to the logits of excluded entries (self-similarity). Finite, so that
# masked entries contribute exp(-1e9) = 0 and never produce inf - inf or 0 * inf.
_MASK = -1e9

LOSSES = ('nt_xent', 'clip_infonce', 'sigmoid')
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


def pair_mask(sensors, pairs: str):
  """The sensor pairs a loss aligns, from config.loss.pairs: '' for all pairs, or
  'a-b,c-d' (unordered pairs of `sensors`). Returns None (all) or a symmetric
  [K, K] numpy bool with a False diagonal, in `sensors` order."""
  if not pairs:
    return None
  index = {s: i for i, s in enumerate(sensors)}
  mask = np.zeros((len(sensors),) * 2, bool)
  for item in pairs.split(","):
    ends = item.strip().split("-")
    if len(ends) != 2 or ends[0] == ends[1] or any(e not in index for e in ends):
      raise ValueError(f"config.loss.pairs: {item.strip()!r} is not a pair 'a-b' of two "
                       f"different sensors of {tuple(sensors)}; expected e.g. "
                       f"'{sensors[0]}-{sensors[-1]}', comma-separated, or '' for all pairs")
    a, b = index[ends[0]], index[ends[1]]
    mask[a, b] = mask[b, a] = True
  return mask


def _pairs_or_all(pairs, k: int) -> np.ndarray:
  if pairs is None:
    return ~np.eye(k, dtype=bool)
  pairs = np.asarray(pairs, bool)
  if pairs.shape != (k, k) or np.any(np.diag(pairs)) or np.any(pairs != pairs.T):
    raise ValueError(f'pairs must be a symmetric [{k}, {k}] mask with a False diagonal, '
                     f'got {pairs.tolist()}.')
  if not pairs.any():
    raise ValueError('pairs must hold at least one pair of sensors.')
  return pairs


# NT-Xent's variants against easy shortcut features (config.loss; 0 / 1: the plain loss):
# hard-negative reweighting and debiasing (Robinson et al., ICLR 2021: beta, tau_plus)
# and implicit feature modification (Robinson et al., NeurIPS 2021: epsilon, alpha).
HARD_NEGATIVE_DEFAULTS = {'hard_negative_beta': 0.0, 'debias_tau_plus': 0.0,
                          'ifm_epsilon': 0.0, 'ifm_alpha': 1.0}


# Pose-kernel negatives (conditional contrastive learning with a kernel, as CCL-K:
# Tsai et al., ICLR 2022): each negative weighted by how near its pose is to the
# anchor's, exp(-(dtheta / pose_kernel_deg)^2 / 2 - |dy, dz|^2 / pose_kernel_mm^2 / 2),
# zero across fingers, plus pose_kernel_mix for every negative. 0 bandwidths: off.
POSE_KERNEL_DEFAULTS = {'pose_kernel_deg': 0.0, 'pose_kernel_mm': 0.0, 'pose_kernel_mix': 0.25}
HARD_NEGATIVE_DEFAULTS.update(POSE_KERNEL_DEFAULTS)


def check_hard_negatives(name: str, hard_negative_beta: float = 0.0, debias_tau_plus: float = 0.0,
                         ifm_epsilon: float = 0.0, ifm_alpha: float = 1.0,
                         pose_kernel_deg: float = 0.0, pose_kernel_mm: float = 0.0,
                         pose_kernel_mix: float = 0.25) -> None:
  """Raises ValueError naming the config.loss key out of range, or set on a loss
  other than nt_xent."""
  ranges = {'hard_negative_beta': (hard_negative_beta, 0.0, 10.0),
            'debias_tau_plus': (debias_tau_plus, 0.0, 0.99),
            'ifm_epsilon': (ifm_epsilon, 0.0, 1.0), 'ifm_alpha': (ifm_alpha, 0.0, 10.0),
            'pose_kernel_deg': (pose_kernel_deg, 0.0, 180.0),
            'pose_kernel_mm': (pose_kernel_mm, 0.0, 100.0),
            'pose_kernel_mix': (pose_kernel_mix, 0.0, 1.0)}
  for key, (value, low, high) in ranges.items():
    if not low <= value <= high:
      raise ValueError(f'config.loss.{key} must be in [{low}, {high}], got {value}')
  if bool(pose_kernel_deg) != bool(pose_kernel_mm):
    raise ValueError('config.loss.pose_kernel_deg and pose_kernel_mm are set together (both > 0: '
                     f'the kernel; both 0: off), got {pose_kernel_deg} and {pose_kernel_mm}')
  if name != 'nt_xent' and (hard_negative_beta or debias_tau_plus or ifm_epsilon or pose_kernel_deg):
    raise ValueError(f'config.loss.hard_negative_beta, debias_tau_plus, ifm_epsilon and '
                     f'pose_kernel_* apply to nt_xent only; config.loss.name is {name!r}')


def pose_kernel_weights(pose, finger, pose_kernel_deg: float, pose_kernel_mm: float,
                        pose_kernel_mix: float):
  """[N, N] weights of example j as a negative for example i (POSE_KERNEL_DEFAULTS):
  `pose` [N, 3] is (y_mm, z_mm, theta_deg) as the batch holds it, `finger` [N]."""
  pose = jnp.asarray(pose, jnp.float32)
  scale = jnp.asarray([pose_kernel_mm, pose_kernel_mm, pose_kernel_deg], jnp.float32)
  d = (pose[:, None, :] - pose[None, :, :]) / scale
  near = jnp.exp(-0.5 * jnp.sum(d * d, axis=-1)) * (finger[:, None] == finger[None, :])
  return pose_kernel_mix + (1.0 - pose_kernel_mix) * near


def _nt_xent_terms(logits, positive, negative, temperature, beta: float, tau_plus: float,
                   weights=None):
  """-log(exp(l_ap) / (sum_p' exp(l_ap') + Ng_a)) per (anchor a, positive p), with
  Robinson et al.'s negative term Ng_a: the M negatives' exp(l) weighted by
  w_aj exp(beta * l) / mean_j (w_aj exp(beta * l)), debiased by tau_plus and clamped
  at M e^{-1/t}; `weights` w ([NK, NK], e.g. the pose kernel; None: all 1).
  beta = tau_plus = 0 and no weights give sum_j exp(l_aj): NT-Xent's denominator.
  Row-shifted by the row's largest candidate logit, so no exp overflows."""
  inv_t = 1.0 / jnp.asarray(temperature, jnp.float32)
  candidate = positive | negative
  top = jnp.max(jnp.where(candidate, logits, _MASK), axis=-1, keepdims=True)
  shifted = logits - top
  neg_exp = jnp.where(negative, jnp.exp(shifted), 0.0)
  pos_exp = jnp.where(positive, jnp.exp(shifted), 0.0)
  m = jnp.sum(negative, axis=-1, keepdims=True).astype(jnp.float32)
  if beta or weights is not None:
    importance = jnp.where(negative, 1.0 if weights is None else weights, 0.0)
    if beta:
      neg_top = jnp.max(jnp.where(negative, logits, _MASK), axis=-1, keepdims=True)
      importance = importance * jnp.where(negative, jnp.exp(beta * (logits - neg_top)), 0.0)
    weighted = jnp.sum(importance * neg_exp, -1, keepdims=True) / (
        jnp.sum(importance, -1, keepdims=True) / jnp.maximum(m, 1.0))
  else:
    weighted = jnp.sum(neg_exp, -1, keepdims=True)
  if tau_plus:
    # Per positive p: (-tau+ M exp(l_ap) + weighted) / (1 - tau+), at least M e^{-1/t}.
    ng = (weighted - tau_plus * m * jnp.exp(shifted)) / (1.0 - tau_plus)
    ng = jnp.maximum(ng, m * jnp.exp(-inv_t - top))
  else:
    ng = jnp.broadcast_to(weighted, logits.shape)
  denominator = jnp.sum(pos_exp, -1, keepdims=True) + ng
  return jnp.log(denominator) - shifted  # Read at the positives only.


def multi_sensor_nt_xent(z, temperature, keep=None, pairs=None, *, hard_negative_beta: float = 0.0,
                         debias_tau_plus: float = 0.0, ifm_epsilon: float = 0.0,
                         ifm_alpha: float = 1.0, negative_weights=None):
  """NT-Xent for K >= 2 sensors; equals `nt_xent` for K = 2.

  Anchors are all N*K embeddings. For anchor a and each of its K-1 positives p
  (same example, other sensor): -log(exp(s_ap) / sum_{j != a} exp(s_aj)).
  Averaged over the positives, then over the anchors. `keep` ([NK, NK] bool,
  rows and columns ordered n*K + k, as `negatives_kept`) drops the negatives it
  marks False from the denominators.

  `pairs` ([K, K] bool, `pair_mask`; None: all) aligns only the sensor pairs it
  marks: an anchor of sensor k has as positives its example's sensors l paired
  with k, and as candidates only sensors paired with k or k itself, so a pair
  left out is never compared, as positive or negative (the DIGIT-as-bridge
  study). Anchors of a sensor in no pair are left out of the mean. All pairs
  give the loss above exactly.

  Against shortcut features (HARD_NEGATIVE_DEFAULTS; the defaults give the loss
  above exactly): `hard_negative_beta` > 0 weights each anchor's negatives by
  exp(beta * logit), so the hardest count most, and `debias_tau_plus` > 0 removes
  the expected share of same-class pairs among them (Robinson et al. 2021, HCL;
  the other positives stay in the denominator, as in the plain loss).
  `ifm_epsilon` > 0 adds `ifm_alpha` times the loss on cosine similarities moved
  adversarially by epsilon (positives - epsilon, negatives + epsilon: implicit
  feature modification, Robinson et al. 2021), which the features shared most
  easily cannot satisfy alone. `negative_weights` ([N, N], `pose_kernel_weights`)
  weights example j among example i's negatives (any sensors), normalised to mean 1
  over each anchor's negatives, so the nearest in pose count most.
  """
  _check_multi(z)
  n, k, _ = z.shape
  linked_sensors = jnp.asarray(_pairs_or_all(pairs, k))
  flat = l2_normalize(z.reshape(n * k, -1))  # row n*K + k
  logits = flat @ flat.T / jnp.asarray(temperature, jnp.float32)
  example, sensor = jnp.repeat(jnp.arange(n), k), jnp.tile(jnp.arange(k), n)
  same_example = example[:, None] == example[None, :]
  linked = linked_sensors[sensor[:, None], sensor[None, :]]
  positive = same_example & linked
  same_sensor = sensor[:, None] == sensor[None, :]
  candidate = jnp.where(same_example, linked, linked | same_sensor)
  if keep is not None:
    candidate = candidate & (positive | keep)
  num_positives = jnp.sum(positive, axis=-1)
  has_positive = num_positives > 0

  def mean_over_anchors(terms):
    per_anchor = jnp.sum(jnp.where(positive, terms, 0.0), axis=-1) / jnp.maximum(num_positives, 1)
    return jnp.sum(jnp.where(has_positive, per_anchor, 0.0)) / jnp.sum(has_positive)

  if not (hard_negative_beta or debias_tau_plus or ifm_epsilon) and negative_weights is None:
    log_p = jax.nn.log_softmax(jnp.where(candidate, logits, _MASK), axis=-1)
    return mean_over_anchors(-log_p)
  negative = candidate & ~positive
  weights = None
  if negative_weights is not None:
    weights = jnp.asarray(negative_weights, jnp.float32)[example[:, None], example[None, :]]
  terms = lambda l: _nt_xent_terms(l, positive, negative, temperature, hard_negative_beta,
                                   debias_tau_plus, weights)
  loss = mean_over_anchors(terms(logits))
  if ifm_epsilon:
    moved = logits + jnp.where(positive, -ifm_epsilon, ifm_epsilon) / jnp.asarray(
        temperature, jnp.float32)
    loss = loss + ifm_alpha * mean_over_anchors(terms(moved))
  return loss


def _cross_logits(z, temperature):
  """[K, K, N, N]: entry (k, l, n, m) is cos(z[n, k], z[m, l]) / t."""
  zn = l2_normalize(z)
  return jnp.einsum('nkd,mld->klnm', zn, zn) / jnp.asarray(temperature, jnp.float32)


def _pair_mean(per_pair, pairs=None):
  """Mean of a [K, K] array over the ordered sensor pairs (k, l) of `pairs`
  ([K, K] bool, `pair_mask`; None: every k != l)."""
  weight = jnp.asarray(_pairs_or_all(pairs, per_pair.shape[0]), jnp.float32)
  return jnp.sum(per_pair * weight) / jnp.sum(weight)


def multi_sensor_clip_infonce(z, temperature, keep=None, pairs=None):
  """Mean over ordered sensor pairs (k, l), k != l, of the cross-entropy of
  the rows of z[:, k] @ z[:, l].T / t; equals `clip_infonce` for K = 2.
  `keep` ([K, K, N, N] bool, as `negatives_kept`) drops the negatives m != n
  it marks False from row (k, l, n). `pairs` (`pair_mask`) keeps only its
  sensor pairs in the mean."""
  _check_multi(z)
  n, k, _ = z.shape
  logits = _cross_logits(z, temperature)
  if keep is not None:
    logits = jnp.where(jnp.eye(n, dtype=bool) | keep, logits, _MASK)
  log_p = jax.nn.log_softmax(logits, axis=-1)  # over the sensor-l candidates m
  ce = -jnp.mean(jnp.diagonal(log_p, axis1=2, axis2=3), axis=-1)  # [K, K]
  return _pair_mean(ce, pairs)


def multi_sensor_sigmoid(z, temperature, bias, keep=None, pairs=None):
  """SigLIP's sigmoid loss (Zhai et al. 2023) over ordered sensor pairs (k, l), k != l.

  Every pair (n, m) is its own binary problem with logit cos(z[n, k], z[m, l]) / t + b,
  label +1 when n = m and -1 otherwise: -(1/N) sum_{n, m} log sigmoid(label * logit).
  Mean over the sensor pairs (those of `pairs`, `pair_mask`, when given). `keep`
  ([K, K, N, N] bool) drops the negative terms it marks False.
  """
  _check_multi(z)
  n = z.shape[0]
  logits = _cross_logits(z, temperature) + jnp.asarray(bias, jnp.float32)
  eye = jnp.eye(n, dtype=bool)
  terms = -jax.nn.log_sigmoid(jnp.where(eye, logits, -logits))
  if keep is not None:
    terms = jnp.where(eye | keep, terms, 0.0)
  return _pair_mean(jnp.sum(terms, axis=(2, 3)) / n, pairs)


def available_negatives(name: str, n: int, k: int) -> int:
  """Negatives per anchor for N examples of K sensors: NT-Xent's come from every
  sensor, (N-1)K; the cross-sensor losses' from the other sensor only, N-1."""
  _check_name(name)
  return (n - 1) * k if name == 'nt_xent' else n - 1


def check_num_negatives(name: str, num_negatives, batch_size: int, num_sensors: int) -> None:
  """Raises ValueError naming config.loss.num_negatives unless 0 (all) or 1..available."""
  if isinstance(num_negatives, bool) or not isinstance(num_negatives, int) or num_negatives < 0:
    raise ValueError('config.loss.num_negatives must be an integer >= 0 (0: all), got '
                     f'{num_negatives!r}')
  available = available_negatives(name, batch_size, num_sensors)
  if num_negatives > available:
    raise ValueError(f'config.loss.num_negatives is {num_negatives}, but {name} at batch '
                     f'{batch_size} has only {available} negatives per anchor')


def negatives_kept(name: str, rng, n: int, k: int, num_negatives: int):
  """Which negatives each anchor keeps: `num_negatives` of its candidates, uniformly
  without replacement, independently per anchor. Laid out as the loss's logits:
  [NK, NK] for nt_xent (row and column n*K + k), [K, K, N, N] for the others.
  Entries that are not negatives (positives, self) are False."""
  if name == 'nt_xent':
    example = jnp.repeat(jnp.arange(n), k)
    negatives = example[:, None] != example[None, :]
  else:
    negatives = jnp.broadcast_to(~jnp.eye(n, dtype=bool), (k, k, n, n))
  # Rank of a uniform draw among each row's negatives (non-negatives rank last).
  draw = jnp.where(negatives, jax.random.uniform(rng, negatives.shape), 2.0)
  rank = jnp.argsort(jnp.argsort(draw, axis=-1), axis=-1)
  return negatives & (rank < num_negatives)


def check_negative_block(negative_block, batch_size: int, num_negatives: int = 0) -> None:
  """Raises ValueError naming config.loss.negative_block unless 0 (the whole batch) or a
  divisor >= 2 of the batch, and not combined with num_negatives."""
  if isinstance(negative_block, bool) or not isinstance(negative_block, int) or negative_block < 0:
    raise ValueError('config.loss.negative_block must be an integer >= 0 (0: the whole batch), '
                     f'got {negative_block!r}')
  if negative_block and (negative_block < 2 or batch_size % negative_block):
    raise ValueError(f'config.loss.negative_block is {negative_block}, but it must be >= 2 and '
                     f'divide the batch of {batch_size} pairs into whole blocks')
  if negative_block and num_negatives:
    raise ValueError('config.loss.negative_block and config.loss.num_negatives cannot be '
                     'combined: choose the negatives by block or at random, not both')


def negatives_in_blocks(name: str, n: int, k: int, block: int):
  """Which negatives each anchor keeps: those of the other examples of its own block
  (examples b*block ... (b+1)*block - 1). Laid out as `negatives_kept`."""
  if name == 'nt_xent':
    example = jnp.repeat(jnp.arange(n), k)
    same_block = (example // block)[:, None] == (example // block)[None, :]
    return same_block & (example[:, None] != example[None, :])
  block_of = jnp.arange(n) // block
  same_block = (block_of[:, None] == block_of[None, :]) & ~jnp.eye(n, dtype=bool)
  return jnp.broadcast_to(same_block, (k, k, n, n))


def _check_name(name: str) -> None:
  if name not in LOSSES:
    raise ValueError(f'Unknown contrastive loss {name!r}; expected one of {LOSSES}.')


def contrastive_loss(name: str, z, temperature, *, bias=0.0, num_negatives: int = 0, rng=None,
                     pairs=None, pose=None, finger=None, negative_block: int = 0, **hard_negatives):
  """Dispatch by config name; z is [N, K, D]. `bias` is the sigmoid loss's logit bias.
  num_negatives > 0 keeps that many random negatives per anchor (drawn with `rng`);
  negative_block > 0 keeps the negatives of the anchor's own block of that many examples.
  `pairs` ([K, K] bool, `pair_mask`; None: all) restricts the sensor pairs aligned.
  `hard_negatives`: NT-Xent's variants (HARD_NEGATIVE_DEFAULTS' keys); the pose
  kernel's need the batch's `pose` [N, 3] and `finger` [N]."""
  _check_name(name)
  check_hard_negatives(name, **hard_negatives)
  kernel = {k: hard_negatives.pop(k, v) for k, v in POSE_KERNEL_DEFAULTS.items()}
  if kernel['pose_kernel_deg']:
    if pose is None or finger is None:
      raise ValueError('config.loss.pose_kernel_* needs the batch\'s pose and finger labels')
    hard_negatives['negative_weights'] = pose_kernel_weights(pose, finger, **kernel)
  n, k = z.shape[0], z.shape[1]
  keep = None
  if num_negatives and pairs is not None:
    raise ValueError('config.loss.num_negatives and config.loss.pairs cannot be combined: '
                     'subsampled negatives are drawn over all sensors')
  if num_negatives:
    check_num_negatives(name, num_negatives, n, k)
    if rng is None:
      raise ValueError('negative subsampling (num_negatives > 0) needs an rng')
    keep = negatives_kept(name, rng, n, k, num_negatives)
  if negative_block:
    check_negative_block(negative_block, n, num_negatives)
    keep = negatives_in_blocks(name, n, k, negative_block)
  if name == 'nt_xent':
    return multi_sensor_nt_xent(z, temperature, keep, pairs, **hard_negatives)
  if name == 'clip_infonce':
    return multi_sensor_clip_infonce(z, temperature, keep, pairs)
  return multi_sensor_sigmoid(z, temperature, bias, keep, pairs)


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
