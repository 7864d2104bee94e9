"""The batch-size sweep end to end on the tiny preset, its runs' configs, and its analysis
maths."""

from __future__ import annotations

import argparse
import json
import os

import numpy as np
import pytest

from cttp_jax.configs import loader
from cttp_jax.rundir import provenance
from experiments.sweep import run as batch_size_sweep
from experiments import claims
from experiments import common
from experiments import reports
from experiments.sweep import report as sweep
from tests import golden


def _checkpoint_state(workdir):
  runs = os.path.join(workdir, "runs")
  return {run: sorted(os.listdir(os.path.join(runs, run, "checkpoints"))) for run in os.listdir(runs)}


def test_tiny_sweep_matches_its_golden_writes_everything_and_resumes(tiny_dataset_dir, tmp_path):
  """Fast tier: the golden check of docs/results.md (tests/golden.py) on the tiny sweep."""
  workdir = str(tmp_path / "sweep")
  args = ["--preset", "tiny", "--workdir", workdir, "--data-dir", tiny_dataset_dir]
  batch_size_sweep.main(args)
  with open(os.path.join(workdir, "sweep_results.json")) as f:
    results = json.load(f)
  run_dirs = [d for runs in results["meta"]["runs"].values() for d in runs]
  golden.check("tiny_sweep", golden.figures(
      {"per_run": results["per_run"], "steps": results["meta"]["steps"]}, run_dirs))
  head = results["provenance"]
  assert head["code"] == provenance.code_identity() and head["stale_runs"] == {}
  assert list(results)[0] == "provenance"  # At the top of the file.
  assert provenance.describe_code(head["code"]) in open(os.path.join(workdir, "sweep_report.md")).read()
  for name in ("sweep_results.json", "sweep_report.md", "sweep_accuracy.png",
               "sweep_tradeoff.png", "sweep_tsne.png"):
    assert os.path.exists(os.path.join(workdir, name)), name
  with open(os.path.join(workdir, "sweep_results.json")) as f:
    results = json.load(f)
  assert set(results["aggregate"]) == {"16", "32"}
  assert results["meta"]["steps"] == {"16": 594 // 16, "32": 594 // 32}
  report = open(os.path.join(workdir, "sweep_report.md")).read()
  assert "Does the trade-off appear?" in report and "In one line:" in report
  assert "| 16 | shared |" in report  # The shared BatchNorm statistics' row.
  assert set(results["claims"]) >= {"unseen_grasps/within rises", "shared/unseen_grasps/across drops"}
  before = _checkpoint_state(workdir)
  mtimes = {p: os.path.getmtime(os.path.join(workdir, "runs", p, "eval", "results.json"))
            for p in before}
  batch_size_sweep.main(args)  # Everything is done: nothing is retrained or re-evaluated.
  assert _checkpoint_state(workdir) == before
  assert mtimes == {p: os.path.getmtime(os.path.join(workdir, "runs", p, "eval", "results.json"))
                    for p in before}


def test_each_run_is_the_training_config_with_arguments():
  """The demo sweep's run at batch 128 on the 1,188-pair demo train split: 10 epochs'
  worth (11,880 pairs) is 92 steps, logged every 4 and checkpointed every 23."""
  config = batch_size_sweep.run_config(common.load_preset("sweep", "demo", "test"), "/data",
                                       128, 43, 1188)
  want = loader.load_config(loader.config_path("demo"))
  want.data.dir = "/data"
  want.seed = 43
  want.train.global_batch_size = 128
  want.train.num_epochs = 0
  want.train.num_examples = 11880
  want.train.log_every_steps = 4
  want.train.checkpoint_every_steps = 23
  assert config == want


def test_bad_sweep_arguments(tmp_path, capsys):
  with pytest.raises(SystemExit):
    batch_size_sweep.main(["--preset", "huge", "--workdir", str(tmp_path)])
  assert "argument --preset: invalid choice: 'huge' (choose from" in capsys.readouterr().err
  with pytest.raises(SystemExit):
    batch_size_sweep.main(["--preset", "tiny", "--workdir", str(tmp_path), "--batch-sizes", "0,16"])
  capsys.readouterr()
  with pytest.raises(SystemExit):
    batch_size_sweep.main(["--preset", "tiny", "--workdir", str(tmp_path / "w"),
                           "--train-config", "nonesuch"])
  err = capsys.readouterr().err
  assert "--train-config: no config named 'nonesuch'" in err and "reference_pose_grouped" in err
  assert not os.path.exists(tmp_path / "w")
  with pytest.raises(SystemExit):
    batch_size_sweep.main(["--preset", "xlarge", "--workdir", str(tmp_path / "w"), "--arms", "nope"])
  assert "--arms: nope not among the preset's arms (steps, authors)" in capsys.readouterr().err


def test_train_config_flag_sweeps_another_setting():
  """--train-config: every run of the sweep starts from that config (here the identity
  study's pose-grouped batches), with the sweep's batch, seed and pairs on top."""
  sweep = common.load_preset("sweep", "reference", "test")
  parser = argparse.ArgumentParser()
  common.add_train_config_flag(parser)
  common.apply_train_config_flag(parser, parser.parse_args(["--train-config",
                                                            "reference_pose_grouped"]), sweep)
  config = batch_size_sweep.run_config(sweep, "/data", 32, 43, 4836)
  assert (config.data.sampler.name, config.loss.temperature) == ("pose_grouped", 0.1)
  assert (config.train.global_batch_size, config.seed, config.train.num_examples) == \
      (32, 43, 48360)


def _summaries(within, across, seeds=3, spread=1.0, halfwidth=2.0):
  """Hand-made per-seed summaries: batch -> [summary per seed], values centred on the given
  means with a seed spread of +-spread, and bootstrap intervals of +-halfwidth."""
  sizes = (16, 32, 64, 128, 256)
  out = {}
  for bs, w, a in zip(sizes, within, across):
    runs = []
    for i in range(seeds):
      offset = spread * (i - (seeds - 1) / 2)
      m = {}
      for setting in ("unseen_grasps", "unseen_tools"):
        for kind, value in (("within", w + offset), ("across", a + offset)):
          m[f"{setting}/{kind}"] = value
          m[f"{setting}/{kind}_ci_low"] = value - halfwidth
          m[f"{setting}/{kind}_ci_high"] = value + halfwidth
      m["unseen_grasps/mixing_z"], m["unseen_grasps/modality_gap_z"] = 0.9, 0.1
      runs.append(m)
    out[bs] = runs
  return out


def test_compare_largest_against_hand_computed_noise():
  """Largest mean 71 vs 61; each side's variance of the mean is (seed variance 1 +
  bootstrap variance (2 / 1.96)^2) / 3 = 0.6804, so the standard error is 1.1665."""
  values = {16: [60.0, 62.0, 61.0], 256: [70.0, 71.0, 72.0]}
  halfwidths = {16: [2.0] * 3, 256: [2.0] * 3}
  up = claims.compare_largest(values, halfwidths, +1)
  assert up["difference"] == pytest.approx(10.0)
  assert up["standard_error"] == pytest.approx(1.16651, rel=1e-4)
  assert up["verdict"] == "reproduced"
  assert claims.compare_largest(values, halfwidths, -1)["verdict"] == "contradicted"
  close = {16: [60.0, 62.0, 61.0], 256: [62.0, 63.0, 61.0]}  # +1 point < 2 x 1.1665.
  assert claims.compare_largest(close, halfwidths, +1)["verdict"] == (
      "not detected at this noise level")
  low, high = claims.mean_interval([70.0, 71.0, 72.0], [2.0] * 3)
  assert (low, high) == pytest.approx((71 - 1.959964 * 0.6804 ** 0.5, 71 + 1.959964 * 0.6804 ** 0.5),
                                      rel=1e-4)
  with pytest.raises(ValueError, match="at least two batch sizes"):
    claims.compare_largest({16: [1.0]}, {}, +1)


def test_intervals_of_accuracies_stay_within_0_and_100():
  """The interval of the mean over seeds is a normal approximation: near 0 % it reached
  below 0 (`1.3 [-0.3, 2.9]`); as every interval of an accuracy it is clipped to
  [0, 100], the rest of it unchanged."""
  runs = [{"acc": v, "acc_ci_low": max(0.0, v - 1.5), "acc_ci_high": v + 1.5}
          for v in (0.0, 1.3, 2.6)]
  halfwidths = reports.halfwidths_of({8: runs}, "acc")[8]
  low, high = claims.mean_interval([0.0, 1.3, 2.6], halfwidths)
  assert low < 0  # The unclipped form, as before.
  assert claims.mean_interval([0.0, 1.3, 2.6], halfwidths, claims.PERCENT) == (0.0, high)
  assert reports.cell_text({8: runs}, 8, "acc") == f"1.3 ± 1.3 [0.0, {high:.1f}]"
  near_100 = [{"acc": v, "acc_ci_low": v - 1.0, "acc_ci_high": min(100.0, v + 1.0)}
              for v in (98.0, 99.5, 100.0)]
  assert reports.cell_text({8: near_100}, 8, "acc").endswith(", 100.0]")
  from experiments.sensor_count import report as sensor_count  # pylint: disable=g-import-not-at-top
  summaries = {"bridge": [{"unseen_grasps/across": r["acc"], "unseen_grasps/across_ci_low":
                           r["acc_ci_low"], "unseen_grasps/across_ci_high": r["acc_ci_high"],
                           "unseen_grasps/chance": 1.0} for r in runs]}
  assert sensor_count.above_chance(summaries, "bridge", "unseen_grasps")["interval"][0] == 0.0


def test_verdict_uses_the_three_words():
  paper_like = sweep.verdict(_summaries([60, 70, 75, 80, 85], [80, 82, 84, 83, 57]))
  assert "rises with batch size. Measured" in paper_like[0]
  assert paper_like[0].count("**reproduced**") == 2
  flat = sweep.verdict(_summaries([70, 70, 70, 70, 70], [60, 60, 60, 60, 61]))
  assert flat[0].count("**not detected at this noise level**") == 2
  falling = sweep.verdict(_summaries([70, 70, 70, 70, 60], [60, 60, 60, 60, 70]))
  assert falling[0].count("**contradicted**") == 2
  assert falling[-1].startswith("In one line: unseen grasps within rises — contradicted")
  found = sweep.claim_results(_summaries([60, 70, 75, 80, 85], [80, 82, 84, 83, 57]))
  assert found["unseen_tools/across drops"]["largest_mean"] == pytest.approx(57.0)
  assert found["unseen_tools/across drops"]["smaller_mean"] == pytest.approx(82.25)


def test_steps_schedule_holds_the_number_of_updates():
  """Schedule 'steps' on the 1,206-pair demo split at 10 epochs: batch 128 takes
  12,060 // 128 = 94 steps under 'examples', so every batch size takes 94 steps."""
  sweep = common.load_preset("sweep", "demo", "test")
  assert common.examples_per_run(sweep, 1206, 16) == 12060  # 'examples': fixed pairs.
  sweep.schedule = "steps"
  for bs in (16, 128, 256):
    config = batch_size_sweep.run_config(sweep, "/data", bs, 42, 1206)
    assert config.train.num_examples == 94 * bs
    assert config.train.num_examples // bs == 94
  assert batch_size_sweep.run_name(sweep, 16, 42) == "bs16_seed42_steps"
  sweep.schedule = "epochs"
  with pytest.raises(ValueError, match="schedule must be one of"):
    batch_size_sweep.run_config(sweep, "/data", 16, 42, 1206)


@pytest.mark.parametrize("scaling,factor", [("none", 1.0), ("sqrt", 2 ** 0.5), ("linear", 2.0)])
def test_learning_rate_scaling_with_batch(scaling, factor):
  sweep = common.load_preset("sweep", "demo", "test")
  sweep.lr_scaling = scaling
  base = batch_size_sweep.run_config(sweep, "/data", 128, 42, 1206).optim.learning_rate
  scaled = batch_size_sweep.run_config(sweep, "/data", 256, 42, 1206).optim.learning_rate
  assert base == pytest.approx(3e-4) and scaled == pytest.approx(3e-4 * factor)
  suffix = "" if scaling == "none" else f"_lr{scaling}"
  assert batch_size_sweep.run_name(sweep, 256, 42) == f"bs256_seed42{suffix}"
  sweep.lr_scaling = "cubic"
  with pytest.raises(ValueError, match="lr_scaling must be one of none, sqrt, linear"):
    batch_size_sweep.run_config(sweep, "/data", 256, 42, 1206)


def _write_metrics(path, steps, value):
  os.makedirs(path, exist_ok=True)
  with open(os.path.join(path, "metrics.jsonl"), "w") as f:
    for step in steps:
      f.write(json.dumps({"step": step, "loss": 1.0,
                          **({"eval/unseen_grasps/knn_within": value + step} if value else {})})
              + "\n")


def test_learning_curves_per_batch_size(tmp_path):
  """Seeds logged at different steps are read at the sparsest seed's steps; no curves: None."""
  _write_metrics(tmp_path / "a", [10, 20, 30, 40], 1.0)
  _write_metrics(tmp_path / "b", [20, 40], 3.0)
  path = reports.plot_learning_curves({16: [str(tmp_path / "a"), str(tmp_path / "b")]},
                                    str(tmp_path / "curves.png"), keys=("unseen_grasps/knn_within",))
  assert path and os.path.getsize(path) > 0
  _write_metrics(tmp_path / "c", [10, 20], 0.0)
  assert reports.plot_learning_curves({16: [str(tmp_path / "c")]}, str(tmp_path / "none.png")) is None


def test_xlarge_preset_is_the_papers_sweep_on_fresh_seeds():
  """Part B of the trade-off issue: the best label-free setting at 32-256 on seeds no
  choice was made with, under the paper's epochs and (32, 256) under batch 128's steps,
  and the authors' setting with their batching at 128 and 256."""
  sweep = common.load_preset("sweep", "xlarge", "test")
  assert sweep.dataset == "xlarge" and sweep.train_config == "reference_pose_grouped"
  assert sorted(sweep.batch_sizes) == [32, 64, 128, 256] and sweep.seeds == (45, 46, 47)
  assert [tuple(a) for a in sweep.arms] == [
      ("steps", "reference_pose_grouped", "steps", (32, 256)),
      ("authors", "reference_authors", "examples", (128, 256))]
  authors = batch_size_sweep.run_config(batch_size_sweep.arm_sweep(sweep, "reference_authors",
                                                                   "examples"), "/d", 128, 45, 19350)
  assert (authors.data.sampler.name, authors.loss.temperature) == ("authors", 0.5)
  steps = batch_size_sweep.arm_sweep(sweep, "reference_pose_grouped", "steps")
  assert batch_size_sweep.run_config(steps, "/d", 256, 45, 19350).train.num_examples == \
      (193500 // 128) * 256


def _runs(values, halfwidth=2.0):
  """Runs with unseen-grasps/tools across and within at `values`, each with a bootstrap
  interval of +- halfwidth."""
  keys = [f"{s}/{k}" for s in ("unseen_grasps", "unseen_tools") for k in ("across", "within")]
  return [{**{key: v for key in keys}, **{f"{key}_ci_low": v - halfwidth for key in keys},
           **{f"{key}_ci_high": v + halfwidth for key in keys}} for v in values]


def test_equal_steps_contrasts_against_a_hand_computed_standard_error():
  """A 'steps' arm beside a main arm under fixed examples: batch 256 at batch 128's steps
  against 128 (the batch at equal steps) and against its own ten-epoch runs (the steps)."""
  main = {128: _runs([80.0, 90.0, 78.0]), 256: _runs([68.0, 75.0, 84.0])}
  arm = {256: _runs([84.0, 91.0, 90.0])}
  meta = {"schedule": "examples", "reference_batch": 128, "steps": {128: 1511, 256: 755}}
  info = {"schedule": "steps", "steps": {256: 1511}}
  lines = sweep.equal_steps_lines(arm, main, info, meta)
  assert len(lines) == 2 and lines[0].startswith("Batch 256 against batch 128 at the same 1511")

  def expected(a, b):  # Written out: seed variance plus bootstrap variance, per group mean.
    boot = (2.0 / 1.959964) ** 2
    se = np.sqrt((np.var(a, ddof=1) + boot) / len(a) + (np.var(b, ddof=1) + boot) / len(b))
    return np.mean(a) - np.mean(b), se

  d, se = expected([84.0, 91.0, 90.0], [80.0, 90.0, 78.0])  # +5.67, s.e. 3.85
  assert f"unseen grasps across {d:+.1f} (s.e. {se:.1f}, no difference detected)" in lines[0]
  d, se = expected([84.0, 91.0, 90.0], [68.0, 75.0, 84.0])  # +12.67, s.e. 5.3
  assert d > 2 * se
  assert f"unseen grasps across {d:+.1f} (s.e. {se:.1f}, higher)" in lines[1]
  assert lines[1].startswith("Batch 256 at 1511 steps against its own 755 in the main arm")
  # Not a steps arm, or steps that are not the reference batch's: nothing to say.
  assert sweep.equal_steps_lines(arm, main, {**info, "schedule": "examples"}, meta) == []
  assert sweep.equal_steps_lines(arm, main, {**info, "steps": {256: 1000}}, meta) == []
  assert sweep.equal_steps_lines(arm, {256: main[256]}, info, meta) == []


def test_detected_is_twice_the_standard_error_either_way():
  # The rule written out: beyond 2 s.e. counts, at 2 s.e. exactly it does not.
  assert claims.detected(4.1, 2.0) == 1
  assert claims.detected(-4.1, 2.0) == -1
  assert claims.detected(4.0, 2.0) == 0
  assert claims.detected(-3.9, 2.0) == 0
  assert claims.detected(0.0, 0.0) == 0
