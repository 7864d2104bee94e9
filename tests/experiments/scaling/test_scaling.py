"""The scaling study: its convergence rule, and the tiny preset end to end."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from tests import golden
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


@pytest.mark.slow
def test_tiny_study_end_to_end(tmp_path):
  """Both tiny variants train, log curves, are evaluated, and land in the report."""
  scaling.main(["--preset", "tiny", "--workdir", str(tmp_path)])
  rows = json.load(open(tmp_path / "scaling_results.json"))["rows"]
  golden.check("tiny_scaling", golden.figures(
      rows, [str(tmp_path / "runs" / name) for name in ("reference", "supervised_both")]))
  assert [r["name"] for r in rows] == ["reference", "supervised_both", "raw_pixels"]
  assert rows[2]["objective"] == "none (raw pixels)" and rows[2]["pairs_seen"] == 0
  rows_trained = rows[:2]
  assert rows[0]["objective"] == "nt_xent"
  assert rows[1]["objective"] == "supervised (bubble+gelslim)"
  for r in rows_trained:
    assert r["steps"] == 20 and r["pairs_seen"] == 320 and r["train_s"] > 0
    assert r["within_ci95"][0] <= r["within"] <= r["within_ci95"][1]
  report = (tmp_path / "scaling_report.md").read_text()
  assert report.count("\n| reference |") == 1 and "| supervised_both |" in report
  assert os.path.getsize(tmp_path / "scaling_curves.png") > 0
  scaling.main(["--preset", "tiny", "--workdir", str(tmp_path)])  # Resumes: nothing retrained.
  assert json.load(open(tmp_path / "scaling_results.json"))["rows"] == rows


def test_training_seconds_from_windows():
  metrics = [{"step": 10, "pairs_per_s": 100.0}, {"step": 30, "pairs_per_s": 200.0},
             {"step": 35}]  # A window without a rate (e.g. only compilation) adds nothing.
  assert scaling.training_seconds(metrics, 16) == pytest.approx(10 * 16 / 100 + 20 * 16 / 200)
