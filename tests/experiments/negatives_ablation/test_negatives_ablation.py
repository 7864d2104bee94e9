"""The negatives ablation: its runs' configs, its verdict rule on hand-made figures,
and the reuse of sweep runs (the tiny preset end to end: test_negatives_ablation_slow.py)."""

from __future__ import annotations

import pytest

from cttp_jax import losses
from cttp_jax.rundir import config_io
from cttp_jax.training import config_checks
from experiments import common
from experiments.negatives_ablation import run as ablation_lib
from experiments.negatives_ablation import report

# The plain loss: every NT-Xent variant off (losses.HARD_NEGATIVE_DEFAULTS).
PLAIN_NT_XENT = tuple(sorted(losses.HARD_NEGATIVE_DEFAULTS.items()))


def _preset(name="tiny"):
  return common.load_preset("negatives_ablation", name, "test")


def test_each_variant_moves_one_thing():
  """Tiny (S = 16) on a 594-pair train split: 1 epoch is 594 pairs."""
  ablation = _preset()
  variants = {v[0]: v for v in ablation.variants}
  config = lambda name: common.variant_config(ablation, variants[name], 43, "/data", 594)
  plain = config("plain_32")
  assert (plain.train.global_batch_size, plain.train.num_examples, plain.seed) == (32, 594, 43)
  assert common.negatives_per_anchor(plain) == 62 and config_checks.step_options(plain) == {
      "num_negatives": 0, "chunk_size": 0, "chunk_loop": "auto", "pairs": "", "negative_block": 0,
      "hard_negatives": PLAIN_NT_XENT}
  fewer = config("negatives_30_at_32")
  assert common.negatives_per_anchor(fewer) == 30 == common.negatives_per_anchor(config("plain_16"))
  assert config_checks.step_options(fewer) == {"num_negatives": 30, "chunk_size": 0,
                                       "chunk_loop": "auto", "pairs": "", "negative_block": 0,
      "hard_negatives": PLAIN_NT_XENT}
  assert config_checks.step_options(config("gradcache_64_bn_16"))["chunk_size"] == 16
  steps = config("steps_of_16_at_32")
  assert steps.train.num_examples == (594 // 16) * 32  # Batch 16's 37 steps.
  sigmoid = config("sigmoid_32")
  assert (sigmoid.loss.name, sigmoid.loss.temperature, sigmoid.model.learnable_temperature) == (
      "sigmoid", 0.1, True)
  assert config("temperature_0.2_16").loss.temperature == 0.2
  for name in variants:
    config_checks.check_config(common.set_fields(config(name), [("data.dir", "/data")]))
  assert ablation_lib.seeds_of(_preset("reference"), "gradcache_512_bn_128") == (42, 43, 44)
  assert ablation_lib.seeds_of(_preset("reference"), "sigmoid_256") == (42,)
  with pytest.raises(SystemExit, match="presets reference, xlarge, demo and tiny"):
    _preset("paper")


def test_the_xlarge_preset_asks_the_sweeps_drop_its_causes():
  """S = 128 on the sweep's setting and seeds; blocks: two batches of 128 in a row, each
  anchor contrasted within its own, so its 254 negatives are batch 128's."""
  ablation = _preset("xlarge")
  assert (ablation.train_config, ablation.small, tuple(ablation.seeds)) == (
      "reference_pose_grouped", 128, (45, 46, 47))
  assert [q[0] for q in ablation.questions] == ["negatives", "bn_batch", "steps", "blocks"]
  names = {v[0] for v in ablation.variants}
  assert {n for _, _, q in ablation.questions for n in q} == names
  assert not any("512" in n for n in names)
  assert all(ablation_lib.seeds_of(ablation, n) == (45, 46, 47) for n in names)
  by_name = {v[0]: v for v in ablation.variants}
  blocks = common.variant_config(ablation, by_name["blocks_128_at_256"], 45, "/data", 19350)
  assert (blocks.train.global_batch_size, blocks.train.num_examples) == (256, 193500)
  assert (blocks.data.sampler.name, blocks.data.sampler.batch_block,
          blocks.loss.negative_block) == ("pose_grouped", 128, 128)
  assert common.negatives_per_anchor(blocks) == 254
  config_checks.check_config(blocks)


def _runs(across, seeds=3, spread=1.0, halfwidth=2.0):
  """Hand-made runs with the given across accuracy (both settings), +-spread over seeds."""
  runs = []
  for i in range(seeds):
    value = across + spread * (i - (seeds - 1) / 2)
    run = {}
    for setting in report.SETTINGS:
      for kind in ("within", "across"):
        run[f"{setting}/{kind}"] = value
        run[f"{setting}/{kind}_ci_low"], run[f"{setting}/{kind}_ci_high"] = (
            value - halfwidth, value + halfwidth)
    runs.append(run)
  return runs


def test_verdicts_follow_the_rule():
  """A 20-point drop, each group's standard error sqrt((1 + (2/1.96)^2) / 3) = 0.82."""
  summaries = {"plain_16": _runs(80), "plain_32": _runs(60),
               "negatives_30_at_32": _runs(79),         # Recovers the drop: supported.
               "gradcache_32_bn_16": _runs(61),         # At most 1 + 2.3 < 10: ruled out.
               "steps_of_16_at_32": _runs(66, seeds=1, halfwidth=15.0),  # Too noisy to say.
               "blocks_16_at_32": _runs(78)}  # 78 - 79 (negatives): the share ruled out.
  found = report.verdicts(summaries, 16)["unseen_grasps"]
  assert found["drop"]["difference"] == pytest.approx(-20.0)
  assert found["negatives per positive"]["verdict"] == report.SUPPORTED
  assert found["BatchNorm batch"]["verdict"] == report.RULED_OUT
  assert found["steps"]["verdict"] == report.NOT_RESOLVED
  share = found["same-pose share of negatives"]
  assert share["verdict"] == report.RULED_OUT
  assert share["contrasts"][0]["difference"] == pytest.approx(-1.0)
  assert "same-sensor negatives" not in found  # Its runs are missing.
  no_drop = report.verdicts({"plain_16": _runs(60), "plain_32": _runs(60),
                             "negatives_30_at_32": _runs(79)}, 16)
  assert no_drop["unseen_tools"]["negatives per positive"]["verdict"] == report.NOT_RESOLVED
  assert report.judge(-10, 1, 2.5, 1) == report.SUPPORTED  # 2.5 > 2.
  assert report.judge(-10, 1, 1.5, 1) == report.RULED_OUT  # 1.5 + 2 < 10 / 2.
  assert report.judge(-10, 1, 1.5, 2) == report.NOT_RESOLVED  # 1.5 + 4 > 5.
  assert report.judge(-1, 1, 5.0, 1) == report.NOT_RESOLVED  # No drop detected.


def test_a_sweep_run_is_reused_only_with_the_same_config(tmp_path):
  ablation = _preset()
  plain = common.variant_config(ablation, ablation.variants[0], 42, "/data", 594)
  config_io.write_config(str(tmp_path / "runs" / "bs16_seed42"), plain)
  assert common.reusable_sweep_run(str(tmp_path), plain, 42) == str(
      tmp_path / "runs" / "bs16_seed42")
  other = common.set_fields(plain.copy_and_resolve_references(), [("optim.learning_rate", 1e-3)])
  assert common.reusable_sweep_run(str(tmp_path), other, 42) is None
  assert common.reusable_sweep_run(str(tmp_path), plain, 43) is None
  assert common.reusable_sweep_run(None, plain, 42) is None
  # A further arm's run (the fixed-steps arm's), found by its config.
  steps = common.variant_config(ablation, {v[0]: v for v in ablation.variants}["steps_of_16_at_32"],
                                42, "/data", 594)
  assert common.reusable_sweep_run(str(tmp_path), steps, 42) is None
  config_io.write_config(str(tmp_path / "arms" / "steps" / "runs" / "bs32_seed42_steps"), steps)
  config_io.write_config(str(tmp_path / "arms" / "other" / "runs" / "bs32_seed42"), plain)
  assert common.reusable_sweep_run(str(tmp_path), steps, 42) == str(
      tmp_path / "arms" / "steps" / "runs" / "bs32_seed42_steps")
