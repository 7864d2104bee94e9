"""Tool classification with a linear probe on frozen features, within and across sensors.

One probe per training sensor, scored on every sensor (every direction of the
features' sensors); within / across pool the directions of base.pooled_sensors.
Settings: feature ('h'), the probe's learning_rate / epochs / batch_size, seed.
Writes results['classification'][setting] (classification_figures).
"""

from __future__ import annotations

import warnings
from typing import Any, Mapping, Sequence

import numpy as np

from cttp_jax.evaluation import bootstrap
from cttp_jax.evaluation import probes
from cttp_jax.evaluation.evaluators import base
from data_prep import sensors as sensors_lib

RESULT_KEY = "classification"
FIELDS = ("feature", "seed") + base.HEAD_FIELDS


def _pair_accuracy_ci(test, correct, pairs, **boot_kw) -> list[float]:
  """CI of the mean accuracy of the (src, dst) `pairs`, one grasp draw for all of them."""
  parts = [(correct[p], *base.grasps_of(test[p[1]], f'{p[0]}->{p[1]} test')) for p in pairs]
  return bootstrap.mean_accuracy_interval(parts, **boot_kw)


def pairwise_classification(train: Mapping[str, Mapping], test: Mapping[str, Mapping],
                            key: str = 'h', num_classes: int | None = None, *,
                            bootstrap_samples: int = bootstrap.NUM_SAMPLES, seed: int = 0,
                            **probe_kw) -> dict[str, Any]:
  """Tool accuracy of every ordered (training sensor, test sensor) pair.

  train / test: {sensor: feats}, any K >= 1 sensors each, rows paired across
  sensors. ONE probe is fitted per training sensor (seeded by `seed`) and
  scored on every test sensor. Returns
    'pairs':   {(src, dst): {'accuracy', 'num_test', 'ci95'}}, in train-major order;
    'correct': {(src, dst): bool [N] per-row correctness} (for pooled intervals);
    'num_classes', 'chance_uniform', 'chance_majority', 'classes'
  with ci95 the 95% percentile interval over `bootstrap_samples` resamples of
  the test grasps (bootstrap.py). Chance is from the first training and test
  sensors' labels, which paired rows share.
  """
  base.check_sensors(train, test)
  boot_kw = dict(num_samples=bootstrap_samples, seed=seed)
  pairs, correct = {}, {}
  for src, train_feats in train.items():
    train_idx, _, classes = probes.remap_labels(train_feats['tool'])
    if num_classes is not None and num_classes != len(classes):
      raise ValueError(f'Expected {num_classes} classes, {src} train has {len(classes)}.')
    params, predict = probes.fit_linear_probe(train_feats[key], train_idx, len(classes), seed=seed,
                                       **probe_kw)
    for dst, test_feats in test.items():
      _, test_idx, _ = probes.remap_labels(train_feats['tool'], test_feats['tool'])
      correct[src, dst] = probes.correct_rows(predict, params, test_feats[key], test_idx)
      predicted = probes.predicted_classes(predict, params, test_feats[key])
      if predicted == 1 and len(np.unique(test_idx)) > 1:
        warnings.warn(f'the {src}->{dst} probe predicts one class for all {len(test_idx)} '
                      'test rows: its accuracy is that class\'s share, not a result',
                      probes.CollapsedProbeWarning, stacklevel=2)
      pairs[src, dst] = {**probes.accuracy_summary(correct[src, dst]), 'predicted_classes': predicted,
                         'ci95': _pair_accuracy_ci(test, correct, [(src, dst)], **boot_kw)}
  first_train, first_test = next(iter(train.values())), next(iter(test.values()))
  train_idx, test_idx, classes = probes.remap_labels(first_train['tool'], first_test['tool'])
  return {'pairs': pairs, 'correct': correct, **probes.chance_levels(train_idx, test_idx, len(classes)),
          'classes': classes.tolist()}


def classification_directions(train: Mapping[str, Mapping], test: Mapping[str, Mapping],
                              key: str = 'h', num_classes: int | None = None, *,
                              bootstrap_samples: int = bootstrap.NUM_SAMPLES, seed: int = 0,
                              **probe_kw) -> dict[str, Any]:
  """Tool accuracy per direction ('B->G': trained on one sensor, tested on another)
  with `within` (the mean of the diagonal) and `across` (the mean off it).

  pairwise_classification on train / test ({sensor: feats}, the same sensors):
  one probe per training sensor, scored on every sensor's test features; then
  classification_figures, within and across over every sensor's directions. `seed`
  seeds the probes and the bootstrap. Two sensors are the paper's B->B, B->G, G->G, G->B.
  """
  found = pairwise_classification(train, test, key, num_classes,
                                  bootstrap_samples=bootstrap_samples, seed=seed, **probe_kw)
  return classification_figures(found, test, list(train),
                                bootstrap_samples=bootstrap_samples, seed=seed)


def classification_figures(found: Mapping[str, Any], test: Mapping[str, Mapping],
                           sensors: Sequence[str], pooled: Sequence[str] | None = None, *,
                           bootstrap_samples: int = bootstrap.NUM_SAMPLES,
                           seed: int = 0) -> dict[str, Any]:
  """pairwise_classification's `found` on `sensors` as results.json has it: each
  direction ('B->G') in train-major order, then `within` and `across`, the means over
  the diagonal and off-diagonal directions of `pooled` (default: `sensors`), with
  `within_ci95` / `across_ci95`: 95% percentile intervals from `bootstrap_samples`
  resamples of the test grasps (bootstrap.py; a mean's directions share the draws,
  seeded by `seed`), then the chance levels and classes."""
  out: dict[str, Any] = {sensors_lib.direction(*p): found['pairs'][p]
                         for p in base.train_major(sensors)}
  for name, pairs in sensors_lib.directions(list(pooled or sensors)).items():
    if pairs:
      out[name] = sum(found['pairs'][p]['accuracy'] for p in pairs) / len(pairs)
      out[f'{name}_ci95'] = _pair_accuracy_ci(test, found['correct'], pairs,
                                              num_samples=bootstrap_samples, seed=seed)
  out.update({k: v for k, v in found.items() if k not in ('pairs', 'correct')})
  return out


splits = base.head_splits


def evaluate(features: Mapping, config, context: base.Context) -> dict[str, Any]:
  out = {}
  for setting in base.SETTINGS:
    found, test, sensors = base.setting_heads(features, setting, pairwise_classification,
                                              config.feature, config, config.seed, context)
    out[setting] = classification_figures(found, test, sensors, base.pooled_sensors(sensors),
                                          seed=config.seed)
  return {"feature": config.feature, RESULT_KEY: out}


def summarise(results: Mapping[str, Any]) -> dict[str, float]:
  out = {}
  for setting, c in results[RESULT_KEY].items():
    for kind in ("within", "across"):
      out[f"{setting}/{kind}"] = 100 * c[kind]
      if f"{kind}_ci95" in c:  # The 95% bootstrap interval over test grasps.
        out[f"{setting}/{kind}_ci_low"], out[f"{setting}/{kind}_ci_high"] = (
            100 * c[f"{kind}_ci95"][0], 100 * c[f"{kind}_ci95"][1])
    out[f"{setting}/chance"] = 100 * c["chance_uniform"]
  return out
