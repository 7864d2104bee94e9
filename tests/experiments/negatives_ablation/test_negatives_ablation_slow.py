"""The negatives ablation, the slow tier: the tiny preset end to end, and its resumption."""

from __future__ import annotations

import json
import os
import shutil

import pytest

from tests import golden
from experiments.negatives_ablation import run as ablation_lib
from tests.experiments.negatives_ablation.test_negatives_ablation import _preset

pytestmark = pytest.mark.slow


def _checkpoints(workdir):
  runs = os.path.join(workdir, "runs")
  return {r: sorted(os.listdir(os.path.join(runs, r, "checkpoints"))) for r in os.listdir(runs)}


def test_tiny_ablation_end_to_end_and_resumes(tiny_dataset_dir, tmp_path):
  workdir = str(tmp_path / "ablation")
  args = ["--preset", "tiny", "--workdir", workdir, "--data-dir", tiny_dataset_dir]
  ablation_lib.main(args)
  with open(os.path.join(workdir, "ablation_results.json")) as f:
    results = json.load(f)
  assert len(results["per_run"]) == len(_preset().variants)
  golden.check("tiny_ablation", golden.figures(
      results["per_run"], [d for dirs in results["meta"]["runs"].values() for d in dirs]))
  assert results["per_run"]["gradcache_64_bn_16"][0]["bn_batch"] == 16
  assert results["per_run"]["negatives_30_at_32"][0]["negatives"] == 30
  assert set(results["verdicts"]["unseen_grasps"]) == {
      "drop", "negatives per positive", "BatchNorm batch", "steps", "same-sensor negatives",
      "temperature"}
  text = open(os.path.join(workdir, "ablation_report.md")).read()
  for heading in ("## Negatives per positive", "## Verdicts", "## Recommendation", "Command:"):
    assert heading in text
  for q in ("negatives", "bn_batch", "steps", "loss", "temperature"):
    assert os.path.exists(os.path.join(workdir, f"ablation_{q}.png")), q
  before = _checkpoints(workdir)
  ablation_lib.main(args)  # Everything is done: nothing is retrained.
  assert _checkpoints(workdir) == before
  # --report-only trains nothing and names what is missing.
  missing = os.path.join(workdir, "runs", "temperature_1.0_32_seed42")
  shutil.rmtree(missing)
  ablation_lib.main(args + ["--report-only"])
  assert not os.path.exists(os.path.join(missing, "checkpoints"))
  with open(os.path.join(workdir, "ablation_results.json")) as f:
    results = json.load(f)
  assert "temperature_1.0_32" not in results["per_run"]
  assert results["meta"]["not_run"] == ["temperature_1.0_32 seed 42"]
  assert "Not run (left out" in open(os.path.join(workdir, "ablation_report.md")).read()
