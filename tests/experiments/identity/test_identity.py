"""The identity study (cttp-identity): its verdict rule, the combined lever, its flags and
named configs (the tiny preset end to end against its golden: test_identity_slow.py)."""

from __future__ import annotations

import os

import pytest

from experiments import common
from experiments.identity import run as identity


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


@pytest.mark.parametrize("flag, value", [("--axis-seeds", "42,x"), ("--data-axes", "huge")])
def test_bad_data_side_flags_are_named_before_any_work(flag, value, tmp_path, capsys):
  with pytest.raises(SystemExit):
    identity.main(["--preset", "tiny", "--workdir", str(tmp_path / "w"), flag, value])
  assert flag in capsys.readouterr().err and not os.path.exists(tmp_path / "w")


def test_straight_to_final_skips_only_confirm_and_combine(tmp_path, capsys):
  assert identity.stages_to_run("final") == ["screen", "confirm", "combine", "final"]
  assert identity.stages_to_run("final", straight_to_final=True) == ["screen", "final"]
  assert identity.stages_to_run("axes", straight_to_final=True) == ["screen", "final", "axes"]
  with pytest.raises(SystemExit):  # Nothing to go straight to before the final stage.
    identity.main(["--preset", "tiny", "--workdir", str(tmp_path / "w"), "--stage", "confirm",
                   "--straight-to-final"])
  assert "--straight-to-final" in capsys.readouterr().err and not os.path.exists(tmp_path / "w")


@pytest.mark.parametrize("name, variant", [("reference_low_temperature", "temperature_0.1"),
                                           ("reference_pose_grouped", "grouped_t0.1"),
                                           ("reference_pose_grouped_own_encoders",
                                            "grouped_t0.1_own_encoders"),
                                           ("reference_pose_grouped_joint_bn",
                                            "grouped_t0.1_joint_bn")])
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


def test_a_batch_over_the_train_pairs_is_named_by_the_studys_command(tiny_dataset_dir, tmp_path):
  """common.run_variant serves several studies: its error names the one that called it."""
  study = common.load_preset("identity", "tiny", "cttp-identity")
  ds = common.ensure_dataset(tiny_dataset_dir, str(tmp_path), study.dataset)
  too_big = ds.num_examples("train") + 1
  with pytest.raises(SystemExit, match=rf"^cttp-identity: error: batch {too_big} exceeds"):
    common.run_variant("cttp-identity", study, ("huge", too_big, "steps", ()), [42], ds,
                       str(tmp_path))
