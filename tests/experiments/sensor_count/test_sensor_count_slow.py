"""The sensor-count study, the slow tier: the tiny preset end to end."""

from __future__ import annotations

import json
import os

import pytest

from tests import golden
from experiments.sensor_count import run as sensor_count

pytestmark = pytest.mark.slow


def test_tiny_study_runs_end_to_end(tiny3_dataset_dir, tmp_path):
  workdir = str(tmp_path / "study")
  sensor_count.main(["--preset", "tiny", "--data-dir", tiny3_dataset_dir, "--workdir", workdir])
  with open(os.path.join(workdir, "sensor_count_results.json")) as f:
    found = json.load(f)
  assert set(found["per_run"]) == {"bubble_gelslim", "all_three", "digit_bridge"}
  golden.check("tiny_sensor_count", golden.figures(
      found["per_run"], [d for dirs in found["meta"]["runs"].values() for d in dirs]))
  runs = found["per_run"]
  # Same images encoded: 3/2 the steps for the two-sensor model.
  assert runs["bubble_gelslim"][0]["images_encoded"] == pytest.approx(
      runs["all_three"][0]["images_encoded"], rel=0.1)
  assert "sensor_pairs/unseen_grasps/acc/digit->bubble" in runs["digit_bridge"][0]
  assert "third_sensor/unseen_grasps/across" in found["verdicts"]
  text = open(os.path.join(workdir, "sensor_count_report.md")).read()
  assert "**simulated**" in text and "cttp-sensors --preset tiny" in text
  for png in ("sensor_count_bg.png", "sensor_count_pairs_all_three.png"):
    assert os.path.getsize(os.path.join(workdir, png)) > 1000
  # Resumable: a second call retrains nothing and writes the same figures.
  sensor_count.main(["--preset", "tiny", "--data-dir", tiny3_dataset_dir, "--workdir", workdir])
  with open(os.path.join(workdir, "sensor_count_results.json")) as f:
    assert json.load(f)["per_run"] == runs
