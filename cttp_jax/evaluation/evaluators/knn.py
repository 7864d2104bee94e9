"""kNN tool accuracy within and across sensors: no head is trained.

For each setting, every test feature takes the majority tool of its k nearest
(cosine) training features, of the same sensor (B->B, G->G) or of the other
(B->G: Bubble train features, GelSlim queries). Settings: feature, k.
Writes results['knn'][setting].
"""

from __future__ import annotations

from typing import Any, Mapping

from cttp_jax.evaluation import metrics
from data_prep import sensors as sensors_lib
from cttp_jax.evaluation.evaluators import base

RESULT_KEY = "knn"
FIELDS = ("feature", "k")


def splits(config) -> tuple[str, ...]:
  del config
  return base.SETTING_SPLITS


def evaluate(features: Mapping, config, context: base.Context) -> dict[str, Any]:
  del context
  key = config.feature
  out = {}
  for setting, (train_split, test_split) in base.SETTINGS.items():
    train, test = features[train_split], features[test_split]
    k = min(config.k, len(train["bubble"][key]))  # A tiny split has fewer than k rows.
    groups = sensors_lib.directions(sensors_lib.TOUCH2TOUCH)
    acc = {sensors_lib.direction(src, dst): metrics.knn_accuracy(
        test[dst][key], test[dst]["tool"], train[src][key], train[src]["tool"], k=k)
           for src, dst in groups["within"] + groups["across"]}
    means = {name: sum(acc[sensors_lib.direction(*p)] for p in pairs) / len(pairs)
             for name, pairs in groups.items()}
    out[setting] = {**acc, **means, "k": int(k), "feature": key}
  return {RESULT_KEY: out}


def summarise(results: Mapping[str, Any]) -> dict[str, float]:
  out = {}
  for setting, r in results[RESULT_KEY].items():
    out[f"{setting}/knn_within"] = 100 * r["within"]
    out[f"{setting}/knn_across"] = 100 * r["across"]
  return out
