"""The identity study (cttp-identity), the slow tier: the tiny preset end to end against its
golden, and its data side."""

from __future__ import annotations

import json
import os

import pytest

from experiments.identity import run as identity
from tests import golden

pytestmark = pytest.mark.slow


def test_tiny_identity_study_end_to_end(tiny_dataset_dir, tmp_path):
  """Screen on validation data, then the named variant's final figures on the test
  splits at fresh seeds; both BatchNorm modes; the golden figures."""
  workdir = str(tmp_path / "identity")
  identity.main(["--preset", "tiny", "--workdir", workdir, "--data-dir", tiny_dataset_dir,
                 "--only", "pose_grouped,hard_negatives", "--stage", "final",
                 "--final", "pose_grouped"])
  with open(os.path.join(workdir, "identity_results.json")) as f:
    found = json.load(f)
  per_run = found["per_run"]
  assert set(per_run["screen"]) == {"authors", "pose_grouped", "hard_negatives"}
  assert set(per_run["final"]) == {"authors", "pose_grouped"}
  assert [r["seed"] for r in per_run["final"]["pose_grouped"]] == [44]
  run = per_run["screen"]["pose_grouped"][0]
  for key in ("unseen_grasps/B->G", "unseen_grasps/pose_theta5_across", "heldout_loss",
              "train_loss_eval", "final_train_loss", "partners/same_tool",
              "shared/unseen_grasps/across"):
    assert key in run, key
  assert set(found["screen"]) == {"pose_grouped", "hard_negatives"}
  assert set(found["final"]) == {"pose_grouped"}
  runs = found["meta"]["runs"]
  for screened in runs["screen"]["pose_grouped"]:  # Chosen on validation: no test split read.
    assert os.path.exists(os.path.join(screened, "eval_val", "results.json"))
    assert not os.path.exists(os.path.join(screened, "eval"))
  for final in runs["final"]["pose_grouped"]:
    results = json.load(open(os.path.join(final, "eval", "results.json")))
    assert {r["inputs"]["heldout"] for r in results.values()} == {"test"}
  golden.check("tiny_identity", golden.figures(
      per_run, [d for stage in runs.values() for dirs in stage.values() for d in dirs]))
  text = open(os.path.join(workdir, "identity_report.md")).read()
  assert "How this was made" in text and "## Verdicts" in text
  assert "## Final figures (test splits" in text and "shared: grasps across" in text
  assert os.path.getsize(os.path.join(workdir, "identity_across.png")) > 1000


def test_tiny_identity_straight_to_final(tiny_dataset_dir, tmp_path):
  """--straight-to-final: the screen, then the final stage's two variants at the fresh
  seeds; no confirm or combine run; the report says the choice rests on the screen."""
  workdir = str(tmp_path / "identity")
  identity.main(["--preset", "tiny", "--workdir", workdir, "--data-dir", tiny_dataset_dir,
                 "--only", "pose_grouped", "--stage", "final", "--final", "pose_grouped",
                 "--straight-to-final"])
  with open(os.path.join(workdir, "identity_results.json")) as f:
    found = json.load(f)
  per_run = found["per_run"]
  assert per_run["confirm"] == {} and per_run["combine"] == {}
  assert list(per_run["final"]) == ["authors", "pose_grouped"]  # The baseline reported first.
  assert found["meta"]["stages_run"] == ["screen", "final"]
  assert not os.path.exists(os.path.join(workdir, "runs", "pose_grouped_seed43"))
  assert "(--straight-to-final)" in open(os.path.join(workdir, "identity_report.md")).read()


def test_tiny_identity_data_side(tiny_dataset_dir, tmp_path):
  """Stage 'axes': the baseline and the best lever on the reference data (the screen's
  seed) and on each sensitivity dataset (tiny: twice the relief) at --axis-seeds, built
  into WORKDIR/axes/<preset>."""
  workdir = str(tmp_path / "identity")
  identity.main(["--preset", "tiny", "--workdir", workdir, "--data-dir", tiny_dataset_dir,
                 "--only", "none", "--axis-seeds", "42,43"])
  with open(os.path.join(workdir, "identity_results.json")) as f:
    axes = json.load(f)["axes"]
  assert list(axes) == ["tiny", "tiny_relief2"]
  relief = axes["tiny_relief2"]
  assert relief["dataset"]["config"] == "tiny_relief2"
  assert relief["dataset"]["dir"].startswith(os.path.join(workdir, "axes", "tiny_relief2"))
  assert set(relief["per_run"]) == {"authors", "grouped_t0.1"}
  assert set(relief["data"]) == {"authors", "grouped_t0.1"}
  assert [r["seed"] for r in relief["per_run"]["grouped_t0.1"]] == [42, 43]
  assert relief["lever"]["seeds"] == 2 and "verdict" in relief["lever"]
  assert axes["tiny"]["lever"]["seeds"] == 1
  # Same grasps, other images: the relief changed the data, not the split.
  assert relief["train_pairs"] == axes["tiny"]["train_pairs"]
  text = open(os.path.join(workdir, "identity_report.md")).read()
  assert "## The data side" in text and "| tiny_relief2 | " in text
  assert os.path.getsize(os.path.join(workdir, "identity_axes.png")) > 1000
  # The tiny config logs no learning curves (no train_evals), so the report links none.
  assert "learning curves of the data side" not in text
  assert not os.path.exists(os.path.join(workdir, "identity_axes_curves.png"))
