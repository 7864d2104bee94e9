"""Alignment of the sensors on each test split, on h and on z (alignment_report below):
retrieval, alignment / uniformity, modality gap, sensor mixing, tool purity.

The report is on the pooled pair (base.pooled_pair: the Bubble and the GelSlim),
its retrieval on every direction of the features' sensors, and with more sensors
each other pair's alignment, modality gap and mixing are under 'pairs'.
Settings: gallery_size (retrieval), k (neighbours for mixing and purity), seed.
Writes results['alignment'][setting][key].
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from cttp_jax.evaluation import bootstrap
from cttp_jax.evaluation import metrics
from cttp_jax.evaluation import pair_matrix
from cttp_jax.evaluation.evaluators import base
from cttp_jax.evaluation.evaluators import knn
from cttp_jax.evaluation.evaluators import retrieval as retrieval_eval
from data_prep import sensors as sensors_lib

RESULT_KEY = "alignment"
FIELDS = ("gallery_size", "k", "seed")
KEYS = ("h", "z")


def alignment(x, y, alpha: float = 2.0) -> float:
  """E ||f(x) - f(y)||^alpha over positive pairs, on L2-normalised rows."""
  d = np.linalg.norm(metrics.l2_normalize(x) - metrics.l2_normalize(y), axis=1)
  return float(np.mean(d ** alpha))


def uniformity(x, t: float = 2.0) -> float:
  """log E exp(-t ||u - v||^2) over distinct pairs i < j (torch.pdist in W&I's code)."""
  u = metrics.l2_normalize(x)
  n = len(u)
  if n < 2:
    raise ValueError('Uniformity needs at least 2 points.')
  terms = []
  for start in range(0, n, metrics.BLOCK):
    # ||u - v||^2 = 2 - 2 u.v for unit vectors; keep only the upper triangle.
    sq = np.maximum(2.0 - 2.0 * u[start:start + metrics.BLOCK] @ u.T, 0.0)
    rows, cols = np.nonzero(np.arange(start, min(start + metrics.BLOCK, n))[:, None] < np.arange(n)[None])
    terms.append(-t * sq[rows, cols])
  logits = np.concatenate(terms)
  top = logits.max()  # log-mean-exp, stable: exp(-t d^2) underflows for large t.
  return float(top + np.log(np.mean(np.exp(logits - top))))


def modality_gap(x, y) -> float:
  """||mean(normalise(x)) - mean(normalise(y))||, Liang et al. (2022)."""
  return float(np.linalg.norm(metrics.l2_normalize(x).mean(0) - metrics.l2_normalize(y).mean(0)))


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
  nn = metrics.knn_indices(pooled, pooled, k, exclude_self=True, query_groups=groups,
                   reference_groups=groups)
  observed = float(np.mean(sensor[nn] != sensor[:, None]))
  n_other = np.where(sensor == 0, n_y, n_x).astype(np.float64)
  candidates = np.full(n_x + n_y, n_x + n_y - 1.0)
  if groups is not None:
    in_x, in_y = metrics.count_in(groups[:n_x], groups), metrics.count_in(groups[n_x:], groups)
    n_other -= np.where(sensor == 0, in_y, in_x)
    candidates -= in_x + in_y - 1
  ideal = float(np.mean(n_other / candidates))
  return {'mixing': observed, 'ideal': ideal, 'normalised': observed / ideal, 'k': int(k),
          'same_grasp_excluded': groups is not None}


def tool_purity(x, y, tool, k: int = 10, grasp=None,
                sensors: Sequence[str] = sensors_lib.TOUCH2TOUCH) -> dict[str, Any]:
  """Leave-one-out kNN tool accuracy: pooled (both sensors), per sensor, and
  across (queries of one sensor, neighbours from the other only; mean of both
  directions). `majority` is the share of the commonest tool, a chance level.

  x and y are paired rows (of the sensors `sensors` names) with labels `tool`. grasp: their grasp keys (as in
  sensor_mixing); with them, no point has a row of its own grasp (its
  partner, or either finger) as a neighbour, in any of the five figures, so
  purity measures whether *other* grasps of the tool are near.
  """
  tool = np.asarray(tool)
  pooled = np.concatenate([np.asarray(x), np.asarray(y)])
  pooled_groups = None if grasp is None else np.r_[np.asarray(grasp), np.asarray(grasp)]
  x_to_y = knn.knn_accuracy(x, tool, y, tool, k, grasp, grasp)
  y_to_x = knn.knn_accuracy(y, tool, x, tool, k, grasp, grasp)
  return {
      'pooled': knn.knn_accuracy(pooled, np.r_[tool, tool], k=k, query_groups=pooled_groups),
      sensors[0]: knn.knn_accuracy(x, tool, k=k, query_groups=grasp),
      sensors[1]: knn.knn_accuracy(y, tool, k=k, query_groups=grasp),
      'across': 0.5 * (x_to_y + y_to_x),
      sensors_lib.direction(*sensors): x_to_y,
      sensors_lib.direction(*sensors[::-1]): y_to_x,
      'majority': float(np.max(np.unique(tool, return_counts=True)[1]) / len(tool)),
      'k': int(k),
      'same_grasp_excluded': grasp is not None,
  }


def _subsample_grasps(feats: Mapping[str, Any], n: int, max_points: int | None, seed: int):
  """(rows, their grasp keys or None, rows per grasp at most) of alignment_report's subsample."""
  idx = metrics.subsample_indices(n, max_points, seed)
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
  n = metrics.check_paired(x_feats, y_feats, key, sensors)
  x = np.asarray(x_feats[key], np.float64)
  y = np.asarray(y_feats[key], np.float64)
  idx, grasp, largest = _subsample_grasps(x_feats, n, max_points, seed)
  return {'key': key, 'alignment': alignment(x, y), 'modality_gap': modality_gap(x, y),
          'sensor_mixing': sensor_mixing(x[idx], y[idx], k=_mixing_k(k_mixing, len(idx), grasp,
                                                                      largest),
                                         grasp_x=grasp, grasp_y=grasp)}


def alignment_report(x_feats: Mapping[str, Any], y_feats: Mapping[str, Any], key: str = 'h', *,
                     gallery_size: int | None = 256, num_galleries: int = 1,
                     max_points: int | None = 2048, k_mixing: int = 10, k_tool: int = 10,
                     seed: int = 0, sensors: Sequence[str] = sensors_lib.TOUCH2TOUCH,
                     retrieval: Mapping[str, Any] | None = None,
                     core: Mapping[str, Any] | None = None) -> dict[str, Any]:
  """All alignment metrics of two sensors (`sensors` names x and y) for one encoder,
  split and feature key; JSON-safe: pair_alignment's figures, retrieval, uniformity
  and tool purity.

  Retrieval uses its own fixed gallery; uniformity, mixing and purity use one
  seeded subsample of at most `max_points` pairs (the same rows for both
  sensors), recorded as `num_pairs_subsample`. Alignment and the modality gap
  are cheap and use every pair. Uniformity is reported on the pooled set of
  both sensors (the spread of the shared space) and per sensor. When the
  features carry 'tool' and 'grasp_id', mixing and purity leave each point's
  own grasp out of its neighbours (sensor_mixing); k is capped by the
  candidates left. `retrieval` and `core`, where given, are this call's
  cross_sensor_retrieval and pair_alignment already computed (an evaluation
  computes each once: the evaluator below); they may hold other sensors' too.
  """
  sensors = tuple(sensors)
  if core is None:
    core = pair_alignment(x_feats, y_feats, key, max_points=max_points, k_mixing=k_mixing,
                          seed=seed, sensors=sensors)
  x = np.asarray(x_feats[key], np.float64)
  y = np.asarray(y_feats[key], np.float64)
  idx, grasp, largest = _subsample_grasps(x_feats, len(x), max_points, seed)
  x_sub, y_sub = x[idx], y[idx]
  report: dict[str, Any] = {
      'key': key,
      'num_pairs': int(len(x)),
      'num_pairs_subsample': int(len(idx)),
      'retrieval': retrieval if retrieval is not None else retrieval_eval.cross_sensor_retrieval(
          x, y, gallery_size=gallery_size, seed=seed, num_galleries=num_galleries,
          sensors=sensors),
      'alignment': core['alignment'],
      'uniformity': {'pooled': uniformity(np.concatenate([x_sub, y_sub])),
                     sensors[0]: uniformity(x_sub), sensors[1]: uniformity(y_sub)},
      'modality_gap': core['modality_gap'],
      'sensor_mixing': core['sensor_mixing'],
  }
  if 'tool' in x_feats:
    k = min(k_tool, len(idx) - largest)
    report['tool_purity'] = tool_purity(x_sub, y_sub, np.asarray(x_feats['tool'])[idx], k=k,
                                        grasp=grasp, sensors=sensors)
  return report


def split_pairs(features: Mapping, split: str, key: str, *, k_mixing: int, seed: int,
                context: base.Context | None) -> dict[tuple[str, str], dict[str, Any]]:
  """pair_alignment of every unordered pair (a, b) of `split`'s sensors (a first in
  the features' order) on `key`, once per evaluation (sensor_pairs reads the same)."""
  feats = features[split]
  return {(a, b): base.once(
      context, ("pair_alignment", split, key, a, b, k_mixing, seed),
      lambda a=a, b=b: pair_alignment(feats[a], feats[b], key, k_mixing=k_mixing, seed=seed,
                                      sensors=(a, b)))
          for a, b in pair_matrix.unordered_pairs(base.sensors_of(features, (split,)))}


def split_report(features: Mapping, split: str, key: str, config,
                 context: base.Context | None) -> dict[str, Any]:
  """alignment_report of `split`'s pooled pair (base.pooled_pair) on `key`, its
  retrieval every direction of the split's sensors (retrieval.split_retrieval) and,
  with more than two sensors, 'pairs': every other pair's pair_alignment by label
  ('B-D')."""
  sensors = base.sensors_of(features, (split,))
  first, second = base.pooled_pair(sensors)
  pairs = split_pairs(features, split, key, k_mixing=config.k, seed=config.seed, context=context)
  found = retrieval_eval.split_retrieval(features, split, key, gallery_size=config.gallery_size,
                                         seed=config.seed, context=context)
  test = features[split]
  report = alignment_report(test[first], test[second], key, gallery_size=config.gallery_size,
                            k_mixing=config.k, k_tool=config.k, seed=config.seed,
                            sensors=(first, second), retrieval=found, core=pairs[first, second])
  others = {sensors_lib.pair_label(a, b): v for (a, b), v in pairs.items()
            if (a, b) != (first, second)}
  if others:  # None with two sensors: their results.json is as it always was.
    report['pairs'] = others
  return report


def splits(config) -> tuple[str, ...]:
  del config
  return tuple(test for _, test in base.SETTINGS.values())


def evaluate(features: Mapping, config, context: base.Context) -> dict[str, Any]:
  out = {}
  for setting, (_, test_split) in base.SETTINGS.items():
    out[setting] = {key: split_report(features, test_split, key, config, context) for key in KEYS}
  return {RESULT_KEY: out}


def summarise(results: Mapping[str, Any]) -> dict[str, float]:
  """Per setting: the pooled pair's figures; retrieval_R@1 the mean over its two
  directions (base.pooled_mean)."""
  out = {}
  for setting, report in results[RESULT_KEY].items():
    h, z = report["h"], report["z"]
    retrieval = z["retrieval"]
    out[f"{setting}/retrieval_R@1"] = 100 * base.pooled_mean(retrieval, lambda d: d["R@1"])
    out[f"{setting}/gallery_size"] = retrieval["gallery_size"]
    out[f"{setting}/mixing_z"] = z["sensor_mixing"]["normalised"]
    out[f"{setting}/mixing_h"] = h["sensor_mixing"]["normalised"]
    out[f"{setting}/tool_purity_h"] = 100 * h["tool_purity"]["pooled"]
    out[f"{setting}/tool_purity_z"] = 100 * z["tool_purity"]["pooled"]
    out[f"{setting}/alignment_z"] = z["alignment"]
    out[f"{setting}/modality_gap_z"] = z["modality_gap"]
  return out
