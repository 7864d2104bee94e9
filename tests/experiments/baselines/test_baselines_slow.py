"""The baselines experiment end to end on the tiny preset (the slow tier)."""

from __future__ import annotations

import json
import os

import pytest

from tests import golden
from experiments.baselines import run as baselines

pytestmark = pytest.mark.slow


def test_tiny_baselines_report(tiny_dataset_dir, tmp_path):
  workdir = str(tmp_path / "baselines")
  baselines.main(["--preset", "tiny", "--workdir", workdir, "--data-dir", tiny_dataset_dir])
  with open(os.path.join(workdir, "baselines_results.json")) as f:
    saved = json.load(f)
  assert set(saved["per_seed"]["42"]) == {"CTTP", "CTTP (shared BN)", "ResNet RI",
                                          "ResNet RI (recalibrated BN)", "T3 PT", "T3 Class PT",
                                          "T3 Pose PT"}
  mean = saved["mean_over_seeds"]["classification"]["ResNet RI (recalibrated BN)"]
  assert mean["bn_stats"] == "recalibrated" and len(mean["unseen_grasps"]["within_ci95"]) == 2
  assert "ImageNet PT" in saved["skipped"]
  golden.check("tiny_baselines", golden.figures(
      saved["mean_over_seeds"], [os.path.join(workdir, "seed42", n) for n in (
          "cttp", "t3_mae", "t3_class", "t3_pose")]))
  classification = open(os.path.join(workdir, "baselines_classification.md")).read()
  pose = open(os.path.join(workdir, "baselines_pose_unseen_grasps.md")).read()
  # The fairness rule: each label-pretrained T3 is judged on the other task only.
  assert "| T3 Pose PT | none |" in classification and "| T3 Class PT |" not in classification
  assert "| CTTP | per_sensor |" in classification and "| CTTP | shared |" in classification
  assert "T3 Class PT" in pose and "| T3 Pose PT" not in pose.split("(paper)")[0]
  for name in ("baselines_report.md", "baselines_classification.png", "baselines_tsne.png"):
    assert os.path.exists(os.path.join(workdir, name))
  assert "simulator" in open(os.path.join(workdir, "baselines_report.md")).read()
