"""Alignment metrics between the two sensors' embeddings; pure numpy.

They make the paper's eyeballed t-SNE claims ("tools cluster, sensors
overlap") measurable. Inputs follow the feature contract: per sensor a dict
{'h': [N, D], 'z': [N, d] (optional), 'tool', 'finger', 'pose', 'grasp_id'},
and row i of the Bubble dict and row i of the GelSlim dict are one example,
i.e. a positive pair.

Conventions (see docs/decisions.md):
  * Similarity is cosine everywhere; embeddings are L2-normalised first.
  * Retrieval ranks are pessimistic under ties: rank = number of gallery items
    at least as similar as the true partner, so a collapsed representation
    gets rank = gallery size, never a lucky R@1.
  * O(N^2) metrics (uniformity, mixing, purity) run on a seeded subsample of
    at most `max_points` pairs, and in row blocks, so memory stays bounded.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from data_prep import sensors as sensors_lib
from cttp_jax.evaluation import bootstrap

_BLOCK = 1024  # Rows per block of a similarity matrix.


def l2_normalize(x, eps: float = 1e-12) -> np.ndarray:
  x = np.asarray(x, np.float64)
  return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), eps)


def cosine_similarity(a, b) -> np.ndarray:
  """[Na, Nb] cosine similarities (float64)."""
  return l2_normalize(a) @ l2_normalize(b).T


def subsample_indices(n: int, size: int | None, seed: int = 0) -> np.ndarray:
  """Sorted seeded subset of range(n) of `size` rows (all rows if n <= size)."""
  if size is None or n <= size:
    return np.arange(n)
  return np.sort(np.random.default_rng(seed).choice(n, size, replace=False))


def check_paired(bubble: Mapping[str, Any], gelslim: Mapping[str, Any], key: str = 'h',
                 sensors: tuple[str, str] = ('bubble', 'gelslim')) -> int:
  """Raises unless the two sensors' feature dicts are row-aligned; returns N.

  `sensors` names the two dicts in the errors (any pair of sensors)."""
  for name, feats in zip(sensors, (bubble, gelslim)):
    if key not in feats:
      raise KeyError(f'{name} features have no {key!r} (keys: {sorted(feats)})')
  n_b, n_g = len(bubble[key]), len(gelslim[key])
  first, second = (sensors_lib.title(s) for s in sensors)
  if n_b != n_g:
    raise ValueError(f'{first} and {second} features are not paired: {n_b} vs {n_g} rows.')
  for label in ('tool', 'finger', 'grasp_id'):
    if label in bubble and label in gelslim and not np.array_equal(bubble[label], gelslim[label]):
      raise ValueError(f'{first} and {second} rows disagree on {label!r}: features are not '
                       'row-aligned.')
  return n_b


# ---- Cross-sensor retrieval ----

def retrieval_ranks(query, gallery) -> np.ndarray:
  """1-based rank of gallery[i] among all gallery rows for query[i] (pessimistic ties)."""
  sim = cosine_similarity(query, gallery)
  positive = np.diag(sim)[:, None]
  return np.sum(sim >= positive, axis=1)


def rank_summary(ranks, ks: Sequence[int] = (1, 5, 10)) -> dict[str, float]:
  ranks = np.asarray(ranks)
  out = {f'R@{k}': float(np.mean(ranks <= k)) for k in ks}
  out['median_rank'] = float(np.median(ranks))
  out['mean_rank'] = float(np.mean(ranks))
  return out


def cross_sensor_retrieval(x, y, *, gallery_size: int | None = 256, seed: int = 0,
                           num_galleries: int = 1, ks: Sequence[int] = (1, 5, 10),
                           sensors: Sequence[str] = sensors_lib.TOUCH2TOUCH) -> dict[str, Any]:
  """Retrieval of the paired row, x querying y's gallery and the reverse, under the
  directions of `sensors` (the names of x and y: 'B->G' and 'G->B' by default).

  A fixed-size gallery keeps R@k comparable across runs and splits (R@1 on
  a gallery of 10k is not R@1 on 256). Each gallery is a seeded subsample of
  paired rows; with num_galleries > 1 the figures are means over galleries
  drawn with seeds seed, seed+1, ... (and `std` holds their spread). R@k are
  fractions in [0, 1].
  """
  x, y = np.asarray(x), np.asarray(y)
  n = len(x)
  if n != len(y):
    raise ValueError(f'Retrieval needs paired rows: {n} vs {len(y)}.')
  forward, backward = (sensors_lib.direction(*sensors), sensors_lib.direction(*sensors[::-1]))
  size = n if gallery_size is None else min(gallery_size, n)
  num_galleries = 1 if size == n else num_galleries  # Every gallery would be the same.
  per_gallery = {forward: [], backward: []}
  for g in range(num_galleries):
    idx = subsample_indices(n, size, seed + g)
    per_gallery[forward].append(rank_summary(retrieval_ranks(x[idx], y[idx]), ks))
    per_gallery[backward].append(rank_summary(retrieval_ranks(y[idx], x[idx]), ks))
  out: dict[str, Any] = {'gallery_size': int(size), 'num_galleries': int(num_galleries)}
  for direction, summaries in per_gallery.items():
    out[direction] = {m: float(np.mean([s[m] for s in summaries])) for m in summaries[0]}
    if num_galleries > 1:
      out[direction]['std'] = {m: float(np.std([s[m] for s in summaries])) for m in summaries[0]}
  return out


def pairwise_retrieval(feats: Mapping[str, Any], **retrieval_kw) -> dict[tuple[str, str], Any]:
  """cross_sensor_retrieval of every unordered pair (a, b) of {sensor: paired rows}, a
  before b in `feats`' order: each result holds both directions ('B->G', 'G->B')."""
  names = list(feats)
  return {(a, b): cross_sensor_retrieval(feats[a], feats[b], sensors=(a, b), **retrieval_kw)
          for i, a in enumerate(names) for b in names[i + 1:]}


# ---- Wang & Isola (2020) alignment / uniformity, modality gap ----

def alignment(x, y, alpha: float = 2.0) -> float:
  """E ||f(x) - f(y)||^alpha over positive pairs, on L2-normalised rows."""
  d = np.linalg.norm(l2_normalize(x) - l2_normalize(y), axis=1)
  return float(np.mean(d ** alpha))


def uniformity(x, t: float = 2.0) -> float:
  """log E exp(-t ||u - v||^2) over distinct pairs i < j (torch.pdist in W&I's code)."""
  u = l2_normalize(x)
  n = len(u)
  if n < 2:
    raise ValueError('Uniformity needs at least 2 points.')
  terms = []
  for start in range(0, n, _BLOCK):
    # ||u - v||^2 = 2 - 2 u.v for unit vectors; keep only the upper triangle.
    sq = np.maximum(2.0 - 2.0 * u[start:start + _BLOCK] @ u.T, 0.0)
    rows, cols = np.nonzero(np.arange(start, min(start + _BLOCK, n))[:, None] < np.arange(n)[None])
    terms.append(-t * sq[rows, cols])
  logits = np.concatenate(terms)
  top = logits.max()  # log-mean-exp, stable: exp(-t d^2) underflows for large t.
  return float(top + np.log(np.mean(np.exp(logits - top))))


def modality_gap(x, y) -> float:
  """||mean(normalise(x)) - mean(normalise(y))||, Liang et al. (2022)."""
  return float(np.linalg.norm(l2_normalize(x).mean(0) - l2_normalize(y).mean(0)))


# ---- kNN on the pooled set: sensor mixing and tool purity ----
#
# A point's own partner (same grasp, other sensor) and its grasp's other
# finger share its tool and contact; as neighbours they would make mixing and
# purity partly re-measure retrieval. With grasp keys given, every row of the
# point's grasp is left out of its neighbour set (and out of the chance level).

def knn_indices(query, reference, k: int, exclude_self: bool = False, query_groups=None,
                reference_groups=None) -> np.ndarray:
  """[Nq, k] indices of the k most cosine-similar reference rows, nearest first.

  With exclude_self, query and reference are the same set and row i never
  lists itself. With query_groups / reference_groups (keys, e.g. grasps), a
  query never lists a reference row of its own group. Ties go to the lower
  index (stable sort), so results are deterministic.
  """
  q, r = l2_normalize(query), l2_normalize(reference)
  if (query_groups is None) != (reference_groups is None):
    raise ValueError('Give both query_groups and reference_groups, or neither.')
  if query_groups is None:
    n_ref = len(r) - (1 if exclude_self else 0)
    where = f'for {len(r)} reference points'
  else:
    query_groups, reference_groups = np.asarray(query_groups), np.asarray(reference_groups)
    if len(query_groups) != len(q) or len(reference_groups) != len(r):
      raise ValueError(f'Groups must have one key per row: {len(query_groups)} for {len(q)} '
                       f'queries, {len(reference_groups)} for {len(r)} reference rows.')
    n_ref = len(r) - int(_count_in(reference_groups, query_groups).max(initial=0))
    where = f'for {len(r)} reference points less each query\'s own group'
  if not 1 <= k <= n_ref:
    raise ValueError(f'k={k} must be in [1, {n_ref}] {where}.')
  out = np.empty((len(q), k), np.int64)
  for start in range(0, len(q), _BLOCK):
    sim = q[start:start + _BLOCK] @ r.T
    if exclude_self:
      rows = np.arange(len(sim))
      sim[rows, start + rows] = -np.inf
    if query_groups is not None:
      sim[query_groups[start:start + _BLOCK, None] == reference_groups[None]] = -np.inf
    out[start:start + _BLOCK] = np.argsort(-sim, axis=1, kind='stable')[:, :k]
  return out


def _count_in(keys, values) -> np.ndarray:
  """For each of `values`, how many times it occurs in `keys`."""
  unique, counts = np.unique(keys, return_counts=True)
  if not len(unique):
    return np.zeros(len(values), np.int64)
  pos = np.minimum(np.searchsorted(unique, values), len(unique) - 1)
  return np.where(unique[pos] == values, counts[pos], 0)


def _pair_groups(grasp_x, grasp_y):
  if (grasp_x is None) != (grasp_y is None):
    raise ValueError('Give grasp keys for both sensors, or neither.')
  return None if grasp_x is None else np.r_[np.asarray(grasp_x), np.asarray(grasp_y)]


def sensor_mixing(x, y, k: int = 10, grasp_x=None, grasp_y=None) -> dict[str, Any]:
  """Share of each point's k nearest neighbours (pooled x and y, self excluded)
  that come from the other sensor, averaged over all points.

  grasp_x / grasp_y: grasp keys of the rows (equal for rows of one grasp, e.g.
  bootstrap.grasp_codes(tool, grasp_id)[0]); with them, rows of a point's own
  grasp (its partner in the other sensor, either finger) are no neighbours,
  so mixing does not re-count retrieval. `ideal` is the expected share if
  sensor identity were independent of the embedding: per point the other
  sensor's share of its candidate neighbours, averaged (n / (2n - 1) for
  paired sets without grasp keys). `normalised` = observed / ideal: 0 means
  fully separated, 1 means as mixed as chance.
  """
  n_x, n_y = len(x), len(y)
  pooled = np.concatenate([np.asarray(x), np.asarray(y)])
  sensor = np.r_[np.zeros(n_x, int), np.ones(n_y, int)]
  groups = _pair_groups(grasp_x, grasp_y)
  nn = knn_indices(pooled, pooled, k, exclude_self=True, query_groups=groups,
                   reference_groups=groups)
  observed = float(np.mean(sensor[nn] != sensor[:, None]))
  n_other = np.where(sensor == 0, n_y, n_x).astype(np.float64)
  candidates = np.full(n_x + n_y, n_x + n_y - 1.0)
  if groups is not None:
    in_x, in_y = _count_in(groups[:n_x], groups), _count_in(groups[n_x:], groups)
    n_other -= np.where(sensor == 0, in_y, in_x)
    candidates -= in_x + in_y - 1
  ideal = float(np.mean(n_other / candidates))
  return {'mixing': observed, 'ideal': ideal, 'normalised': observed / ideal, 'k': int(k),
          'same_grasp_excluded': groups is not None}


def _vote(neighbour_labels: np.ndarray) -> np.ndarray:
  """Majority vote per row; a tie goes to the tied class of the nearest neighbour."""
  out = np.empty(len(neighbour_labels), neighbour_labels.dtype)
  for i, row in enumerate(neighbour_labels):
    classes, counts = np.unique(row, return_counts=True)
    tied = classes[counts == counts.max()]
    out[i] = next(label for label in row if label in tied)  # row is nearest first.
  return out


def knn_accuracy(query, query_labels, reference=None, reference_labels=None, k: int = 10,
                 query_groups=None, reference_groups=None) -> float:
  """kNN (cosine, majority vote) accuracy; leave-one-out when reference is None.

  Groups (e.g. grasp keys) keep each query's own group out of its
  neighbours; leave-one-out uses query_groups for both sides.
  """
  query_labels = np.asarray(query_labels)
  if reference is None:
    nn = knn_indices(query, query, k, exclude_self=True, query_groups=query_groups,
                     reference_groups=query_groups)
    predicted = _vote(query_labels[nn])
  else:
    nn = knn_indices(query, reference, k, query_groups=query_groups,
                     reference_groups=reference_groups)
    predicted = _vote(np.asarray(reference_labels)[nn])
  return float(np.mean(predicted == query_labels))


def tool_purity(x, y, tool, k: int = 10, grasp=None) -> dict[str, Any]:
  """Leave-one-out kNN tool accuracy: pooled (both sensors), per sensor, and
  across (queries of one sensor, neighbours from the other only; mean of both
  directions). `majority` is the share of the commonest tool, a chance level.

  x and y are paired rows with labels `tool`. grasp: their grasp keys (as in
  sensor_mixing); with them, no point has a row of its own grasp (its
  partner, or either finger) as a neighbour, in any of the five figures, so
  purity measures whether *other* grasps of the tool are near.
  """
  tool = np.asarray(tool)
  pooled = np.concatenate([np.asarray(x), np.asarray(y)])
  pooled_groups = None if grasp is None else np.r_[np.asarray(grasp), np.asarray(grasp)]
  b_to_g = knn_accuracy(x, tool, y, tool, k, grasp, grasp)
  g_to_b = knn_accuracy(y, tool, x, tool, k, grasp, grasp)
  return {
      'pooled': knn_accuracy(pooled, np.r_[tool, tool], k=k, query_groups=pooled_groups),
      'bubble': knn_accuracy(x, tool, k=k, query_groups=grasp),
      'gelslim': knn_accuracy(y, tool, k=k, query_groups=grasp),
      'across': 0.5 * (b_to_g + g_to_b),
      'B->G': b_to_g,
      'G->B': g_to_b,
      'majority': float(np.max(np.unique(tool, return_counts=True)[1]) / len(tool)),
      'k': int(k),
      'same_grasp_excluded': grasp is not None,
  }


def _subsample_grasps(feats: Mapping[str, Any], n: int, max_points: int | None, seed: int):
  """(rows, their grasp keys or None, rows per grasp at most) of alignment_report's subsample."""
  idx = subsample_indices(n, max_points, seed)
  grasp, largest = None, 1
  if 'tool' in feats and 'grasp_id' in feats:
    grasp = bootstrap.grasp_codes(feats['tool'], feats['grasp_id'])[0][idx]
    largest = int(np.bincount(grasp).max())  # Rows per grasp in one sensor.
  return idx, grasp, largest


def _mixing_k(k: int, num_rows: int, grasp, largest: int) -> int:
  # Candidates per point: all others, less its grasp's other rows when excluded.
  return min(k, 2 * num_rows - 1 if grasp is None else 2 * (num_rows - largest))


def pair_alignment(x_feats: Mapping[str, Any], y_feats: Mapping[str, Any], key: str = 'z', *,
                   max_points: int | None = 2048, k_mixing: int = 10, seed: int = 0,
                   sensors: tuple[str, str] = ('x', 'y')) -> dict[str, Any]:
  """alignment, modality_gap and sensor_mixing of two sensors' paired features,
  computed as alignment_report computes them (same subsample, k and grasp
  exclusion), for any pair of sensors (`sensors` names them in errors); JSON-safe."""
  n = check_paired(x_feats, y_feats, key, sensors)
  x = np.asarray(x_feats[key], np.float64)
  y = np.asarray(y_feats[key], np.float64)
  idx, grasp, largest = _subsample_grasps(x_feats, n, max_points, seed)
  return {'key': key, 'alignment': alignment(x, y), 'modality_gap': modality_gap(x, y),
          'sensor_mixing': sensor_mixing(x[idx], y[idx], k=_mixing_k(k_mixing, len(idx), grasp,
                                                                      largest),
                                         grasp_x=grasp, grasp_y=grasp)}


def alignment_report(bubble_feats: Mapping[str, Any], gelslim_feats: Mapping[str, Any],
                     key: str = 'h', *, gallery_size: int | None = 256, num_galleries: int = 1,
                     max_points: int | None = 2048, k_mixing: int = 10, k_tool: int = 10,
                     seed: int = 0) -> dict[str, Any]:
  """All alignment metrics for one encoder, split and feature key; JSON-safe.

  Retrieval uses its own fixed gallery; uniformity, mixing and purity use one
  seeded subsample of at most `max_points` pairs (the same rows for both
  sensors), recorded as `num_pairs_subsample`. Alignment and the modality gap
  are cheap and use every pair. Uniformity is reported on the pooled set of
  both sensors (the spread of the shared space) and per sensor. When the
  features carry 'tool' and 'grasp_id', mixing and purity leave each point's
  own grasp out of its neighbours (sensor_mixing); k is capped by the
  candidates left.
  """
  n = check_paired(bubble_feats, gelslim_feats, key)
  b = np.asarray(bubble_feats[key], np.float64)
  g = np.asarray(gelslim_feats[key], np.float64)
  idx, grasp, largest = _subsample_grasps(bubble_feats, n, max_points, seed)
  b_sub, g_sub = b[idx], g[idx]
  report: dict[str, Any] = {
      'key': key,
      'num_pairs': int(n),
      'num_pairs_subsample': int(len(idx)),
      'retrieval': cross_sensor_retrieval(b, g, gallery_size=gallery_size, seed=seed,
                                          num_galleries=num_galleries),
      'alignment': alignment(b, g),
      'uniformity': {
          'pooled': uniformity(np.concatenate([b_sub, g_sub])),
          'bubble': uniformity(b_sub),
          'gelslim': uniformity(g_sub),
      },
      'modality_gap': modality_gap(b, g),
      'sensor_mixing': sensor_mixing(b_sub, g_sub, k=_mixing_k(k_mixing, len(idx), grasp, largest),
                                     grasp_x=grasp, grasp_y=grasp),
  }
  if 'tool' in bubble_feats:
    k = min(k_tool, len(idx) - largest)
    report['tool_purity'] = tool_purity(b_sub, g_sub, np.asarray(bubble_feats['tool'])[idx], k=k,
                                        grasp=grasp)
  return report
