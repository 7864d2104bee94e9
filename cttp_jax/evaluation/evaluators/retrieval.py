"""Cross-sensor retrieval on one split, on h and on z: does each sensor retrieve its partner?

cttp-train's end-of-training check. Settings: split, gallery_size (fixed, so
runs compare), seed. Writes results['retrieval'] = {'split', 'h', 'z'}, each
key with 'gallery_size', 'num_galleries', R@k and ranks per direction (every
ordered pair of the features' sensors: 'B->G', 'G->B', ...) and 'chance_R@1'.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from cttp_jax.evaluation import metrics
from cttp_jax.evaluation.evaluators import base
from data_prep import sensors as sensors_lib

RESULT_KEY = "retrieval"
FIELDS = ("split", "gallery_size", "seed")
KEYS = ("h", "z")


def retrieval_ranks(query, gallery) -> np.ndarray:
  """1-based rank of gallery[i] among all gallery rows for query[i] (pessimistic ties)."""
  sim = metrics.cosine_similarity(query, gallery)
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
    idx = metrics.subsample_indices(n, size, seed + g)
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


def retrieval_directions(feats: Mapping[str, Any], **retrieval_kw) -> dict[str, Any]:
  """pairwise_retrieval merged: {'gallery_size', 'num_galleries', and every ordered
  pair's direction ('B->G', 'G->B', 'B->D', ...)}; the pairs agree on the first two
  (paired rows: every sensor has as many). Two sensors: cross_sensor_retrieval's."""
  out: dict[str, Any] = {}
  for result in pairwise_retrieval(feats, **retrieval_kw).values():
    out.update(result)
  return out


def split_retrieval(features: Mapping, split: str, key: str, *, gallery_size: int | None,
                    seed: int, context: base.Context | None) -> dict[str, Any]:
  """retrieval_directions of `split`'s sensors on `key` (one gallery), once per
  evaluation: this evaluator, alignment and sensor_pairs read the same."""
  sensors = base.sensors_of(features, (split,))
  return base.once(
      context, ("retrieval", split, key, tuple(sensors), gallery_size, seed),
      lambda: retrieval_directions({s: features[split][s][key] for s in sensors},
                                   gallery_size=gallery_size, seed=seed))


def splits(config) -> tuple[str, ...]:
  return (config.split,)


def evaluate(features: Mapping, config, context: base.Context) -> dict[str, Any]:
  out: dict[str, Any] = {"split": config.split}
  for key in KEYS:
    result = split_retrieval(features, config.split, key, gallery_size=config.gallery_size,
                             seed=config.seed, context=context)
    out[key] = {**result, "chance_R@1": 1.0 / result["gallery_size"]}
  return {RESULT_KEY: out}


def summarise(results: Mapping[str, Any]) -> dict[str, float]:
  """retrieval/<key>_R@1: the mean R@1 (percent) of the pooled directions
  (base.pooled_labels: B->G and G->B)."""
  r = results[RESULT_KEY]
  return {f"retrieval/{key}_R@1": 100 * base.pooled_mean(r[key], lambda d: d["R@1"])
          for key in KEYS}
