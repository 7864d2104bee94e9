"""In-hand pose with per-finger MLP heads on frozen features, within and across sensors.

Settings: feature ('h'), the head's learning_rate / epochs / batch_size, seed.
Writes results['pose'][setting] (probes.cross_sensor_pose).
"""

from __future__ import annotations

from typing import Any, Mapping

from cttp_jax.evaluation import probes
from cttp_jax.evaluation.evaluators import base

RESULT_KEY = "pose"
FIELDS = ("feature", "seed") + base.HEAD_FIELDS


def splits(config) -> tuple[str, ...]:
  del config
  return base.SETTING_SPLITS


def evaluate(features: Mapping, config, context: base.Context) -> dict[str, Any]:
  del context
  out = {}
  for setting, (train_split, test_split) in base.SETTINGS.items():
    train, test = features[train_split], features[test_split]
    out[setting] = probes.cross_sensor_pose(
        train["bubble"], train["gelslim"], test["bubble"], test["gelslim"], key=config.feature,
        **base.head_kwargs(config, config.seed))
  return {RESULT_KEY: out}
