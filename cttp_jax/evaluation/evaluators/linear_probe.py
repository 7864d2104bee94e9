"""Tool classification with a linear probe on frozen features, within and across sensors.

Settings: feature ('h'), the probe's learning_rate / epochs / batch_size, seed.
Writes results['classification'][setting] (probes.classification_directions).
"""

from __future__ import annotations

from typing import Any, Mapping

from cttp_jax.evaluation import probes
from cttp_jax.evaluation.evaluators import base

RESULT_KEY = "classification"
FIELDS = ("feature", "seed") + base.HEAD_FIELDS


splits = base.head_splits


def evaluate(features: Mapping, config, context: base.Context) -> dict[str, Any]:
  del context
  return {"feature": config.feature, RESULT_KEY: base.per_setting_heads(features, config, probes.classification_directions)}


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
