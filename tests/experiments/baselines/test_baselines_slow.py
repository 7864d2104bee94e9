"""The baselines experiment end to end on the tiny preset, and the encoders."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from tests import golden
from cttp_jax.configs import tiny
from cttp_jax.evaluation import encoders
from experiments.baselines import run as baselines


def test_random_init_encoder_is_deterministic_and_named():
  a = encoders.random_init(tiny.get_config(), seed=3)
  b = encoders.random_init(tiny.get_config(), seed=3)
  c = encoders.random_init(tiny.get_config(), seed=4)
  x = np.random.default_rng(0).normal(size=(6, 16, 16, 3)).astype(np.float32)
  np.testing.assert_array_equal(a.embed(x, "bubble", 4)[0], b.embed(x, "bubble", 4)[0])
  assert not np.allclose(a.embed(x, "bubble", 4)[0], c.embed(x, "bubble", 4)[0])
  assert a.identity() == b.identity() != c.identity()
  assert a.identity()["name"] == "resnet_ri"


@pytest.mark.slow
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
