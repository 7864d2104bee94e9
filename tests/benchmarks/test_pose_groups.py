"""benchmarks/pose_groups.py: the same-pose negatives the docs quote come from the
sampler itself, on the `large` train split's labels (no data built)."""

from __future__ import annotations

import numpy as np

from benchmarks import pose_groups
from cttp_jax.configs import common
from cttp_jax.data import samplers


def test_large_train_labels_and_same_pose_negatives():
  labels = pose_groups.train_labels("large")
  assert len(labels["finger"]) == 4836  # The `large` train split (docs/reports/*/report.md).
  sampler = samplers.SamplerConfig(**common.POSE_GROUPED_SAMPLER)
  bins = samplers.pose_bins(labels, sampler)
  assert bins.max() + 1 == 672 and np.bincount(bins).max() == 9  # 336 poses x 2 fingers.
  negatives, sizes = pose_groups.same_pose_negatives(labels, 128, sampler, seed=42, epoch=0)
  assert negatives.max() == 14 and np.all(negatives % 2 == 0)  # A full group of 8: 2 x 7.
  # Groups are rarely full: 6.9-7.5 same-pose negatives per anchor on average (the docs).
  assert 6.0 < negatives.mean() < 8.5 and (negatives == 14).mean() < 0.15
  assert sizes.min() >= 2 and sizes.max() <= 9
