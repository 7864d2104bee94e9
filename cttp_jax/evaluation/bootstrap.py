"""Percentile bootstrap confidence intervals over test grasps; pure numpy.

The unit of resampling is the grasp, a (tool, grasp_id) pair: its two
fingers, and for across-sensor figures its rows in either sensor (or in
either direction of a pooled pair of directions), enter a resample together
or not at all. Fingers of one grasp share tool and pose, so resampling rows
would treat them as independent and make intervals too narrow.

Resample b draws G grasps uniformly with replacement from the G distinct
grasps present, numbered in the sorted order of their (tool, grasp_id):

    draws = np.random.default_rng(seed).integers(G, size=(num_samples, G))

and a row's weight in resample b is how often its grasp was drawn. Every
statistic here is a weighted mean or variance over rows, which is the
statistic of the concatenated rows of the drawn grasps. The interval is the
(1 - level) / 2 and (1 + level) / 2 percentiles (np.percentile, linear) of
the resampled statistic. Deterministic given `seed`.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from data_prep.pose import POSE_FIELDS

NUM_SAMPLES = 1000
LEVEL = 0.95


def grasp_codes(tool, grasp_id) -> tuple[np.ndarray, int]:
  """(code per row in 0..G-1, G): rows with equal (tool, grasp_id) share a code."""
  tool, grasp_id = np.asarray(tool).ravel(), np.asarray(grasp_id).ravel()
  if tool.shape != grasp_id.shape:
    raise ValueError(f'tool and grasp_id must have one entry per row, got {tool.shape} and '
                     f'{grasp_id.shape}.')
  if not len(tool):
    raise ValueError('A bootstrap over grasps needs at least one row.')
  pairs = np.stack([tool.astype(np.int64), grasp_id.astype(np.int64)], axis=1)
  _, codes = np.unique(pairs, axis=0, return_inverse=True)
  return codes.ravel(), int(codes.max()) + 1


def grasp_counts(num_grasps: int, num_samples: int = NUM_SAMPLES, seed: int = 0) -> np.ndarray:
  """[num_samples, num_grasps] times each grasp is drawn in each resample."""
  if num_samples < 1:
    raise ValueError(f'num_samples must be >= 1, got {num_samples}.')
  draws = np.random.default_rng(seed).integers(num_grasps, size=(num_samples, num_grasps))
  flat = draws + num_grasps * np.arange(num_samples)[:, None]
  return np.bincount(flat.ravel(), minlength=num_samples * num_grasps).reshape(
      num_samples, num_grasps).astype(np.float64)


def row_weights(tool, grasp_id, num_samples: int = NUM_SAMPLES, seed: int = 0) -> np.ndarray:
  """[num_samples, N] weight of each row in each resample (its grasp's count)."""
  codes, num_grasps = grasp_codes(tool, grasp_id)
  return grasp_counts(num_grasps, num_samples, seed)[:, codes]


def percentile_interval(values, level: float = LEVEL) -> list[float]:
  """[low, high]: the central `level` percentile interval of resampled values."""
  if not 0 < level < 1:
    raise ValueError(f'level must be in (0, 1), got {level}.')
  tail = 50.0 * (1.0 - level)
  low, high = np.percentile(np.asarray(values, np.float64), [tail, 100.0 - tail])
  return [float(low), float(high)]


def _weighted_mean(weights, values) -> np.ndarray:
  """[B] weighted means of values [N] (or [B, ...] broadcastable) per resample."""
  return np.sum(weights * values, axis=-1) / np.sum(weights, axis=-1)


def _split_weights(parts: Sequence[tuple[Any, Any, Any]], num_samples: int, seed: int):
  """Per part, [B, n_part] weights from one draw over the grasps of all parts."""
  tools = np.concatenate([np.asarray(p[1]).ravel() for p in parts])
  grasps = np.concatenate([np.asarray(p[2]).ravel() for p in parts])
  weights = row_weights(tools, grasps, num_samples, seed)
  bounds = np.cumsum([0] + [len(np.asarray(p[1]).ravel()) for p in parts])
  return [weights[:, a:b] for a, b in zip(bounds[:-1], bounds[1:])]


def mean_accuracy_interval(parts: Sequence[tuple[Any, Any, Any]], *,
                           num_samples: int = NUM_SAMPLES, seed: int = 0,
                           level: float = LEVEL) -> list[float]:
  """CI of the mean over parts of each part's accuracy.

  parts: (correct [n], tool [n], grasp_id [n]) per direction, e.g. B->B and
  G->G for 'within'. One set of grasp draws serves every part, so a grasp
  drawn twice counts twice in each direction.
  """
  for correct, tool, _ in parts:
    if np.asarray(correct).shape != np.asarray(tool).shape:
      raise ValueError(f'correct has shape {np.asarray(correct).shape}, its tool labels '
                       f'{np.asarray(tool).shape}: one entry per row expected.')
  weights = _split_weights(parts, num_samples, seed)
  accuracies = [_weighted_mean(w, np.asarray(p[0], np.float64)) for w, p in zip(weights, parts)]
  return percentile_interval(np.mean(accuracies, axis=0), level)


def accuracy_interval(correct, tool, grasp_id, *, num_samples: int = NUM_SAMPLES, seed: int = 0,
                      level: float = LEVEL) -> list[float]:
  """CI of the accuracy (mean of per-row 0/1 correctness) over grasp resamples."""
  return mean_accuracy_interval([(correct, tool, grasp_id)], num_samples=num_samples, seed=seed,
                                level=level)


def pose_intervals(err, tool, grasp_id, *, num_samples: int = NUM_SAMPLES, seed: int = 0,
                   level: float = LEVEL) -> dict[str, Any]:
  """CIs of `probes.pose_error_stats` of signed errors err [N, 3] (y, z, theta).

  {axis: {'mean': [lo, hi], 'std': [lo, hi]}, 'theta_within_5': [lo, hi],
  'theta_within_10': [lo, hi]}; std is the population std of the resampled
  rows. Pooled directions are passed as concatenated rows with their labels.
  """
  err = np.asarray(err, np.float64)
  if err.ndim != 2 or err.shape[1] != len(POSE_FIELDS) or len(err) != np.asarray(tool).size:
    raise ValueError(f'err must be [N, 3] with one row per label, got {err.shape} for '
                     f'{np.asarray(tool).size} labels.')
  weights = row_weights(tool, grasp_id, num_samples, seed)
  out: dict[str, Any] = {}
  for i, axis in enumerate(POSE_FIELDS):
    mean = _weighted_mean(weights, err[:, i])
    var = _weighted_mean(weights, (err[None, :, i] - mean[:, None]) ** 2)
    out[axis] = {'mean': percentile_interval(mean, level),
                 'std': percentile_interval(np.sqrt(var), level)}
  abs_theta = np.abs(err[:, 2])
  for degrees in (5, 10):
    out[f'theta_within_{degrees}'] = percentile_interval(
        _weighted_mean(weights, (abs_theta <= degrees).astype(np.float64)), level)
  return out
