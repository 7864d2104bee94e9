"""kNN tool accuracy within and across sensors: no head is trained.

For each setting, every test feature takes the majority tool of its k nearest
(cosine) training features, of the same sensor (B->B, G->G) or of another
(B->G: Bubble train features, GelSlim queries), for every direction of the
features' sensors; within / across pool those of base.pooled_sensors.
Settings: feature, k.
Writes results['knn'][setting].
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from cttp_jax.evaluation import metrics
from cttp_jax.evaluation.evaluators import base
from data_prep import sensors as sensors_lib

RESULT_KEY = "knn"
FIELDS = ("feature", "k")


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
    nn = metrics.knn_indices(query, query, k, exclude_self=True, query_groups=query_groups,
                     reference_groups=query_groups)
    predicted = _vote(query_labels[nn])
  else:
    nn = metrics.knn_indices(query, reference, k, query_groups=query_groups,
                     reference_groups=reference_groups)
    predicted = _vote(np.asarray(reference_labels)[nn])
  return float(np.mean(predicted == query_labels))


def splits(config) -> tuple[str, ...]:
  del config
  return base.SETTING_SPLITS


def evaluate(features: Mapping, config, context: base.Context) -> dict[str, Any]:
  del context
  key = config.feature
  out = {}
  for setting, (train_split, test_split) in base.SETTINGS.items():
    train, test = features[train_split], features[test_split]
    sensors = base.sensors_of(features, (train_split, test_split))
    k = min(config.k, len(train[sensors[0]][key]))  # A tiny split has fewer than k rows.
    every = sensors_lib.directions(sensors)
    acc = {sensors_lib.direction(src, dst): knn_accuracy(
        test[dst][key], test[dst]["tool"], train[src][key], train[src]["tool"], k=k)
           for src, dst in every["within"] + every["across"]}
    means = {name: sum(acc[sensors_lib.direction(*p)] for p in pairs) / len(pairs)
             for name, pairs in sensors_lib.directions(base.pooled_sensors(sensors)).items()
             if pairs}
    out[setting] = {**acc, **means, "k": int(k), "feature": key}
  return {RESULT_KEY: out}


def summarise(results: Mapping[str, Any]) -> dict[str, float]:
  out = {}
  for setting, r in results[RESULT_KEY].items():
    out[f"{setting}/knn_within"] = 100 * r["within"]
    out[f"{setting}/knn_across"] = 100 * r["across"]
  return out
