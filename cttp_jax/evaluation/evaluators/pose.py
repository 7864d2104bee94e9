"""In-hand pose with per-finger MLP heads on frozen features, within and across sensors.

Settings: feature ('h'), the head's learning_rate / epochs / batch_size, seed.
Writes results['pose'][setting] (probes.pose_directions).
"""

from __future__ import annotations

from typing import Any, Mapping

from cttp_jax.evaluation import probes
from cttp_jax.evaluation.evaluators import base

RESULT_KEY = "pose"
FIELDS = ("feature", "seed") + base.HEAD_FIELDS


splits = base.head_splits


def evaluate(features: Mapping, config, context: base.Context) -> dict[str, Any]:
  del context
  return {RESULT_KEY: base.per_setting_heads(features, config, probes.pose_directions)}
