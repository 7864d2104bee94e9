"""The scaling study, the slow tier: the tiny preset end to end."""

from __future__ import annotations

import json
import os

import pytest

from tests import golden
from experiments.scaling import run as scaling

pytestmark = pytest.mark.slow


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
