"""The offline insertion proxy (cttp_jax/evaluation/insertion.py): class and pose heads
trained on Bubble features of unseen_tools_val, run on GelSlim features of unseen_tools_test
(base.pooled_pair's first and second sensor).

Settings: feature, seed, num_trials, theta_tol_deg, yz_tol_mm, and the heads'
settings `probe` and `pose` (learning_rate / epochs / batch_size each).
Writes results['insertion_proxy'].
"""

from __future__ import annotations

from typing import Any, Mapping

from cttp_jax.evaluation import insertion as insertion_lib
from cttp_jax.evaluation.evaluators import base

RESULT_KEY = "insertion_proxy"
FIELDS = ("feature", "seed", "num_trials", "theta_tol_deg", "yz_tol_mm", "probe", "pose")
TRAIN_SPLIT, TEST_SPLIT = "unseen_tools_val", "unseen_tools_test"


def splits(config) -> tuple[str, ...]:
  del config
  return TRAIN_SPLIT, TEST_SPLIT


def evaluate(features: Mapping, config, context: base.Context) -> dict[str, Any]:
  del context
  # One direction, as the robot's: heads on the pooled pair's first sensor, run on its second.
  src, dst = base.pooled_pair(base.sensors_of(features, (TRAIN_SPLIT, TEST_SPLIT)))
  return {RESULT_KEY: insertion_lib.insertion_proxy(
      features[TRAIN_SPLIT][src], features[TEST_SPLIT][dst], config.feature,
      num_trials=config.num_trials, theta_tol_deg=config.theta_tol_deg,
      yz_tol_mm=config.yz_tol_mm, seed=config.seed,
      probe_kw=base.head_kwargs(config.probe, config.seed),
      pose_kw=base.head_kwargs(config.pose, config.seed), sensors=(src, dst))}


def summarise(results: Mapping[str, Any]) -> dict[str, float]:
  return {"insertion_successes": results[RESULT_KEY]["successes"]}
