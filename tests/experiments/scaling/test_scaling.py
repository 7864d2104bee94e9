"""The scaling study: its convergence rule and its timings (the tiny preset end to end:
test_scaling_slow.py)."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.scaling import run as scaling


def test_a_rising_curve_has_not_flattened():
  assert scaling.has_flattened(np.linspace(10, 50, 16) + np.tile([0.5, -0.5], 8)) is False


def test_a_noisy_plateau_has_flattened():
  rng = np.random.default_rng(0)
  curve = np.concatenate([np.linspace(10, 40, 8), 40 + rng.normal(0, 2, 12)])
  assert scaling.has_flattened(curve) is True


def test_too_few_points_say_nothing():
  assert scaling.has_flattened(np.arange(7.0)) is None


def test_flattening_matches_a_written_out_two_window_test():
  values = np.array([1, 3, 2, 5, 6, 5, 7, 7.5, 8, 7.8, 8.2, 8.1])
  last, before = values[-3:], values[-6:-3]
  se = np.sqrt(last.var(ddof=1) / 3 + before.var(ddof=1) / 3)
  assert scaling.has_flattened(values) == (abs(last.mean() - before.mean()) <= 2 * se)


def test_training_seconds_from_windows():
  metrics = [{"step": 10, "pairs_per_s": 100.0}, {"step": 30, "pairs_per_s": 200.0},
             {"step": 35}]  # A window without a rate (e.g. only compilation) adds nothing.
  assert scaling.training_seconds(metrics, 16) == pytest.approx(10 * 16 / 100 + 20 * 16 / 200)
