"""Cross-sensor retrieval on one split, on h and on z: does each sensor retrieve its partner?

cttp-train's end-of-training check. Settings: split, gallery_size (fixed, so
runs compare), seed. Writes results['retrieval'] = {'split', 'h', 'z'}, each
key with R@k, ranks and 'chance_R@1'.
"""

from __future__ import annotations

from typing import Any, Mapping

from cttp_jax.evaluation import metrics
from cttp_jax.evaluation.evaluators import base

RESULT_KEY = "retrieval"
FIELDS = ("split", "gallery_size", "seed")
KEYS = ("h", "z")


def splits(config) -> tuple[str, ...]:
  return (config.split,)


def evaluate(features: Mapping, config, context: base.Context) -> dict[str, Any]:
  del context
  feats = features[config.split]
  out: dict[str, Any] = {"split": config.split}
  for key in KEYS:
    result = metrics.cross_sensor_retrieval(feats["bubble"][key], feats["gelslim"][key],
                                            gallery_size=config.gallery_size, seed=config.seed)
    result["chance_R@1"] = 1.0 / result["gallery_size"]
    out[key] = result
  return {RESULT_KEY: out}


def summarise(results: Mapping[str, Any]) -> dict[str, float]:
  r = results[RESULT_KEY]
  return {f"retrieval/{key}_R@1": 100 * 0.5 * (r[key]["B->G"]["R@1"] + r[key]["G->B"]["R@1"])
          for key in KEYS}
