"""Alignment of the two sensors on each test split, on h and on z (metrics.alignment_report):
retrieval, alignment / uniformity, modality gap, sensor mixing, tool purity.

Settings: gallery_size (retrieval), k (neighbours for mixing and purity), seed.
Writes results['alignment'][setting][key].
"""

from __future__ import annotations

from typing import Any, Mapping

from cttp_jax.evaluation import metrics
from cttp_jax.evaluation.evaluators import base

RESULT_KEY = "alignment"
FIELDS = ("gallery_size", "k", "seed")
KEYS = ("h", "z")


def splits(config) -> tuple[str, ...]:
  del config
  return tuple(test for _, test in base.SETTINGS.values())


def evaluate(features: Mapping, config, context: base.Context) -> dict[str, Any]:
  del context
  out = {}
  for setting, (_, test_split) in base.SETTINGS.items():
    test = features[test_split]
    out[setting] = {key: metrics.alignment_report(
        test["bubble"], test["gelslim"], key, gallery_size=config.gallery_size,
        k_mixing=config.k, k_tool=config.k, seed=config.seed) for key in KEYS}
  return {RESULT_KEY: out}


def summarise(results: Mapping[str, Any]) -> dict[str, float]:
  out = {}
  for setting, report in results[RESULT_KEY].items():
    h, z = report["h"], report["z"]
    retrieval = z["retrieval"]
    out[f"{setting}/retrieval_R@1"] = 100 * 0.5 * (retrieval["B->G"]["R@1"] +
                                                   retrieval["G->B"]["R@1"])
    out[f"{setting}/gallery_size"] = retrieval["gallery_size"]
    out[f"{setting}/mixing_z"] = z["sensor_mixing"]["normalised"]
    out[f"{setting}/mixing_h"] = h["sensor_mixing"]["normalised"]
    out[f"{setting}/tool_purity_h"] = 100 * h["tool_purity"]["pooled"]
    out[f"{setting}/tool_purity_z"] = 100 * z["tool_purity"]["pooled"]
    out[f"{setting}/alignment_z"] = z["alignment"]
    out[f"{setting}/modality_gap_z"] = z["modality_gap"]
  return out
