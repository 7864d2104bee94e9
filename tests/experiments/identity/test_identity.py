"""The identity study (cttp-identity): its verdict rule, the combined lever, and (slow)
the tiny preset end to end against its golden."""

from __future__ import annotations

import json
import os

import pytest

from experiments import common
from experiments.identity import run as identity
from tests import golden


def _runs(values, halfwidth=2.0):
  return [{"unseen_grasps/across": v, "unseen_grasps/across_ci_low": v - halfwidth,
           "unseen_grasps/across_ci_high": v + halfwidth} for v in values]


def test_a_lever_counts_only_beyond_twice_its_standard_error():
  summaries = {"authors": _runs([20.0, 21.0, 19.0]), "big": _runs([40.0, 41.0, 39.0]),
               "small": _runs([21.0, 22.0, 20.0]), "worse": _runs([5.0, 6.0, 4.0])}
  assert identity.lever_effect(summaries, "big", "authors")["verdict"] == identity.RAISED
  assert identity.lever_effect(summaries, "small", "authors")["verdict"] == identity.NOT_DETECTED
  assert identity.lever_effect(summaries, "worse", "authors")["verdict"] == identity.LOWERED
  effect = identity.lever_effect(summaries, "big", "authors")
  assert effect["difference"] == pytest.approx(20.0) and effect["seeds"] == 3


def test_combined_variant_joins_the_confirmed_levers_fields():
  study = common.load_preset("identity", "reference", "test")
  assert identity.combined_variant(study, ["pose_grouped"]) is None
  name, batch, schedule, fields = identity.combined_variant(study, ["pose_grouped", "ifm"])
  assert (name, batch, schedule) == ("combined", 128, "examples")
  assert dict(fields)["loss.ifm_epsilon"] == 0.1 and dict(fields)["data.sampler"]["name"] == \
      "pose_grouped"
  # A lever that already holds the others' fields is the combination: nothing new to train.
  assert identity.combined_variant(study, ["grouped_t0.1", "grouped_t0.1_own_encoders"]) is None


def test_every_lever_is_off_in_the_paper_config():
  from cttp_jax.configs import loader  # pylint: disable=g-import-not-at-top
  paper = loader.load_config("paper")
  assert paper.data.sampler.name == "random" and not any(paper.data.view_augment.values())
  assert (paper.loss.hard_negative_beta, paper.loss.debias_tau_plus, paper.loss.ifm_epsilon) == \
      (0.0, 0.0, 0.0)


def test_choices_are_made_on_other_seeds_than_the_figures():
  """The screen, the confirmation and the final figures use three disjoint sets of
  seeds, and only the final stage reads a test split."""
  for preset in ("reference", "xlarge", "demo", "tiny"):
    study = common.load_preset("identity", preset, "test")
    screen, confirm, final = (set(study[k]) for k in ("screen_seeds", "seeds", "final_seeds"))
    assert not (screen & confirm) and not (final & (screen | confirm)), preset
    assert study.bn_modes == ("shared",)
    assert dict(study.variants[0][3])["data.sampler"]["name"] == "authors"
  assert {s: h for s, h in identity.STAGE_HELDOUT.items() if h == "test"} == {"final": "test"}


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.parametrize("flag, value", [("--axis-seeds", "42,x"), ("--data-axes", "huge")])
def test_bad_data_side_flags_are_named_before_any_work(flag, value, tmp_path, capsys):
  with pytest.raises(SystemExit):
    identity.main(["--preset", "tiny", "--workdir", str(tmp_path / "w"), flag, value])
  assert flag in capsys.readouterr().err and not os.path.exists(tmp_path / "w")


@pytest.mark.parametrize("name, variant", [("reference_low_temperature", "temperature_0.1"),
                                           ("reference_pose_grouped", "grouped_t0.1"),
                                           ("reference_pose_grouped_own_encoders",
                                            "grouped_t0.1_own_encoders")])
def test_the_named_configs_are_the_screened_variants(name, variant):
  """cttp_jax/configs/<name>.py trains what the study measured as `variant` (10 epochs
  of the large train split, 4,836 pairs)."""
  from cttp_jax.configs import loader  # pylint: disable=g-import-not-at-top
  from cttp_jax.rundir import config_io  # pylint: disable=g-import-not-at-top
  study = common.load_preset("identity", "reference", "test")
  variant = next(v for v in study.variants if v[0] == variant)
  measured = common.variant_config(study, variant, 42, "/data", 4836)
  named = loader.load_config(loader.config_path(name), ["data.dir=/data"])
  strip = lambda c: {k: v for k, v in config_io.config_to_dict(c).items() if k != "train"}
  assert strip(named) == strip(measured)
  # 10 epochs of whole batches (370 steps) against 10 x 4,836 pairs (377): within 2 %.
  named_steps, measured_steps = named.train.num_epochs * (4836 // 128), measured.train.num_examples // 128
  assert named.loss.temperature == 0.1 and (named_steps, measured_steps) == (370, 377)


@pytest.mark.slow
def test_transfer_diagnostics_on_a_tiny_run(tiny_trained_run, tmp_path):
  """experiments/transfer_diagnostics: every diagnostic runs on a tiny run, reads no test
  split, and mixing statistics at the two ends equals the run's own and the shared set."""
  from experiments.transfer_diagnostics import run as transfer  # pylint: disable=g-import-not-at-top
  from cttp_jax.evaluation import features as features_lib  # pylint: disable=g-import-not-at-top
  read = []
  real = features_lib.compute_features
  with pytest.MonkeyPatch.context() as mp:
    mp.setattr(features_lib, "compute_features",
               lambda enc, ds, split, *a, **k: read.append(split) or real(enc, ds, split, *a, **k))
    transfer.main(["--runs", tiny_trained_run, "--workdir", str(tmp_path / "td")])
  assert not [s for s in read if s.endswith("_test")]
  found = json.load(open(tmp_path / "td" / "transfer_results.json"))["runs"][0]
  ends = {p["layers"]: p for p in found["partial"] if p["order"] == "per-sensor first"}
  n = max(ends)
  assert ends[n]["unseen_grasps/across"] == pytest.approx(found["own"]["unseen_grasps/across"])
  assert ends[0]["unseen_grasps/across"] == pytest.approx(found["shared"]["unseen_grasps/across"])
  assert len(found["layers"]) == n and set(found["tools_train_share"]["own"]) == {"0.25", "0.5", "1"}
  assert "## `" in open(tmp_path / "td" / "transfer_report.md").read()


def test_a_batch_over_the_train_pairs_is_named_by_the_studys_command(tiny_dataset_dir, tmp_path):
  """common.run_variant serves several studies: its error names the one that called it."""
  study = common.load_preset("identity", "tiny", "cttp-identity")
  ds = common.ensure_dataset(tiny_dataset_dir, str(tmp_path), study.dataset)
  too_big = ds.num_examples("train") + 1
  with pytest.raises(SystemExit, match=rf"^cttp-identity: error: batch {too_big} exceeds"):
    common.run_variant("cttp-identity", study, ("huge", too_big, "steps", ()), [42], ds,
                       str(tmp_path))
