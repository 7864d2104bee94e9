"""Similarity primitives the evaluators share; pure numpy.

Cosine similarity, seeded subsamples, the paired-rows check and the k nearest
neighbours (blocked, with a point's own group left out). What is computed with
them lives with the evaluator named for it: retrieval, alignment (uniformity,
modality gap, sensor mixing, tool purity), knn (cttp_jax/evaluation/evaluators/).
Inputs follow the feature contract: per sensor a dict {'h': [N, D], 'z': [N, d]
(optional), 'tool', 'finger', 'pose', 'grasp_id'}; row i of two sensors' dicts is
one example, i.e. a positive pair.

Conventions (see docs/decisions.md):
  * Similarity is cosine everywhere; embeddings are L2-normalised first.
  * Retrieval ranks are pessimistic under ties: rank = number of gallery items
    at least as similar as the true partner, so a collapsed representation
    gets rank = gallery size, never a lucky R@1.
  * O(N^2) metrics (uniformity, mixing, purity) run on a seeded subsample of
    at most `max_points` pairs, and in row blocks, so memory stays bounded.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from data_prep import sensors as sensors_lib

BLOCK = 1024  # Rows per block of a similarity matrix.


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


def check_paired(a: Mapping[str, Any], b: Mapping[str, Any], key: str = 'h',
                 sensors: tuple[str, str] = sensors_lib.TOUCH2TOUCH) -> int:
  """Raises unless two sensors' feature dicts are row-aligned; returns N.

  `sensors` names the two dicts in the errors (any pair of sensors)."""
  for name, feats in zip(sensors, (a, b)):
    if key not in feats:
      raise KeyError(f'{name} features have no {key!r} (keys: {sorted(feats)})')
  n_a, n_b = len(a[key]), len(b[key])
  first, second = (sensors_lib.title(s) for s in sensors)
  if n_a != n_b:
    raise ValueError(f'{first} and {second} features are not paired: {n_a} vs {n_b} rows.')
  for label in ('tool', 'finger', 'grasp_id'):
    if label in a and label in b and not np.array_equal(a[label], b[label]):
      raise ValueError(f'{first} and {second} rows disagree on {label!r}: features are not '
                       'row-aligned.')
  return n_a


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
    n_ref = len(r) - int(count_in(reference_groups, query_groups).max(initial=0))
    where = f'for {len(r)} reference points less each query\'s own group'
  if not 1 <= k <= n_ref:
    raise ValueError(f'k={k} must be in [1, {n_ref}] {where}.')
  out = np.empty((len(q), k), np.int64)
  for start in range(0, len(q), BLOCK):
    sim = q[start:start + BLOCK] @ r.T
    if exclude_self:
      rows = np.arange(len(sim))
      sim[rows, start + rows] = -np.inf
    if query_groups is not None:
      sim[query_groups[start:start + BLOCK, None] == reference_groups[None]] = -np.inf
    out[start:start + BLOCK] = np.argsort(-sim, axis=1, kind='stable')[:, :k]
  return out


def count_in(keys, values) -> np.ndarray:
  """For each of `values`, how many times it occurs in `keys`."""
  unique, counts = np.unique(keys, return_counts=True)
  if not len(unique):
    return np.zeros(len(values), np.int64)
  pos = np.minimum(np.searchsorted(unique, values), len(unique) - 1)
  return np.where(unique[pos] == values, counts[pos], 0)


