"""In-hand pose with per-finger MLP heads on frozen features, within and across sensors.

One set of heads per training sensor, run on every sensor; within / across pool
the directions of base.pooled_sensors. Settings: feature ('h'), the head's
learning_rate / epochs / batch_size, seed.
Writes results['pose'][setting] (pose_figures).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from cttp_jax.evaluation import bootstrap
from cttp_jax.evaluation import probes
from cttp_jax.evaluation.evaluators import base
from data_prep import sensors as sensors_lib

RESULT_KEY = "pose"
FIELDS = ("feature", "seed") + base.HEAD_FIELDS


def _pose_eval(heads, feats, key) -> dict[str, Any]:
  pred = probes.predict_pose_per_finger(heads, feats, key).astype(np.float64)
  true = np.asarray(feats['pose'], np.float64)
  finger = np.asarray(feats['finger'])
  out = probes.pose_error_stats(pred, true)  # Pooled over both fingers.
  out['per_finger'] = {f'finger_{int(f)}': probes.pose_error_stats(pred[finger == f], true[finger == f])
                       for f in np.unique(finger)}
  return out, pred - true


def pose_estimation(train_feats: Mapping, test_feats: Mapping, key: str = 'h',
                    **pose_kw) -> dict[str, Any]:
  """Per-finger pose heads fitted on train, error stats on test (pooled and per finger)."""
  return _pose_eval(probes.fit_pose_per_finger(train_feats, key, **pose_kw), test_feats, key)[0]


def pairwise_pose(train: Mapping[str, Mapping], test: Mapping[str, Mapping], key: str = 'h', *,
                  bootstrap_samples: int = bootstrap.NUM_SAMPLES, seed: int = 0,
                  **pose_kw) -> dict[str, Any]:
  """Pose errors of every ordered (training sensor, test sensor) pair.

  train / test: {sensor: feats}, any K >= 1 sensors each. ONE set of
  per-finger heads is fitted per training sensor and run on every test
  sensor. Returns
    'pairs':  {(src, dst): probes.pose_error_stats (pooled over fingers, with 'per_finger')
               plus 'ci95' (bootstrap.pose_intervals) and 'abs_error':
               {axis: {'mean', 'ci95'}}, the mean absolute error per pose field};
    'errors': {(src, dst): signed errors [N, 3]} (for pooled figures).
  Intervals: 95% percentile, `bootstrap_samples` resamples of the test grasps.
  """
  base.check_sensors(train, test)
  boot_kw = dict(num_samples=bootstrap_samples, seed=seed)
  pairs, errors = {}, {}
  for src, train_feats in train.items():
    heads = probes.fit_pose_per_finger(train_feats, key, seed=seed, **pose_kw)
    for dst, test_feats in test.items():
      found, err = _pose_eval(heads, test_feats, key)
      grasps = base.grasps_of(test_feats, f'{src}->{dst} test')
      found['ci95'] = bootstrap.pose_intervals(err, *grasps, **boot_kw)
      found['abs_error'] = {
          axis: {'mean': float(np.mean(np.abs(err[:, i]))),
                 'ci95': bootstrap.mean_accuracy_interval([(np.abs(err[:, i]), *grasps)],
                                                          **boot_kw)}  # Any per-row mean.
          for i, axis in enumerate(probes.POSE_AXES)}
      pairs[src, dst], errors[src, dst] = found, err
  return {'pairs': pairs, 'errors': errors}


def pose_directions(train: Mapping[str, Mapping], test: Mapping[str, Mapping], key: str = 'h',
                    *, bootstrap_samples: int = bootstrap.NUM_SAMPLES, seed: int = 0,
                    **pose_kw) -> dict[str, Any]:
  """Pose errors per direction; `within` and `across` pool the signed errors of their
  directions (both fingers) before the stats.

  pairwise_pose on train / test ({sensor: feats}, the same sensors), then
  pose_figures (within and across over every sensor's directions). `seed` seeds the
  heads and the bootstrap.
  """
  found = pairwise_pose(train, test, key, bootstrap_samples=bootstrap_samples, seed=seed,
                        **pose_kw)
  return pose_figures(found, test, list(train), bootstrap_samples=bootstrap_samples,
                      seed=seed)


def pose_figures(found: Mapping[str, Any], test: Mapping[str, Mapping], sensors: Sequence[str],
                 pooled: Sequence[str] | None = None, *,
                 bootstrap_samples: int = bootstrap.NUM_SAMPLES, seed: int = 0) -> dict[str, Any]:
  """pairwise_pose's `found` on `sensors` as results.json has it: each direction in
  train-major order (less the per-field absolute errors), then `within` and `across`
  over the directions of `pooled` (default: `sensors`), their signed errors pooled.
  Each figure carries `ci95`: 95% percentile intervals (bootstrap.pose_intervals) from
  `bootstrap_samples` resamples of the test grasps, seeded by `seed`; a pooled figure
  brings a grasp's rows of all its directions together."""
  boot_kw = dict(num_samples=bootstrap_samples, seed=seed)
  out: dict[str, Any] = {}
  for p in base.train_major(sensors):
    out[sensors_lib.direction(*p)] = {k: v for k, v in found['pairs'][p].items() if k != 'abs_error'}
  for name, pairs in sensors_lib.directions(list(pooled or sensors)).items():
    if not pairs:
      continue
    err = np.concatenate([found['errors'][p] for p in pairs])
    grasps = [base.grasps_of(test[p[1]], f'{sensors_lib.direction(*p)} test') for p in pairs]
    tool, grasp_id = (np.concatenate([g[i] for g in grasps]) for i in (0, 1))
    out[name] = probes.pose_error_stats(err, np.zeros_like(err))
    out[name]['ci95'] = bootstrap.pose_intervals(err, tool, grasp_id, **boot_kw)
  return out


splits = base.head_splits


def evaluate(features: Mapping, config, context: base.Context) -> dict[str, Any]:
  out = {}
  for setting in base.SETTINGS:
    found, test, sensors = base.setting_heads(features, setting, pairwise_pose, config.feature,
                                              config, config.seed, context)
    out[setting] = pose_figures(found, test, sensors, base.pooled_sensors(sensors),
                                seed=config.seed)
  return {RESULT_KEY: out}
