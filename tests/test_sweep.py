"""The batch-size sweep end to end on the tiny preset, its runs' configs, and its analysis
maths."""

from __future__ import annotations

import json
import os

import pytest

from cttp_jax.configs import loader
from experiments import batch_size_sweep
from experiments import common
from experiments import sweep_report as sweep


def _checkpoint_state(workdir):
  runs = os.path.join(workdir, "runs")
  return {run: sorted(os.listdir(os.path.join(runs, run, "checkpoints"))) for run in os.listdir(runs)}


@pytest.mark.slow
def test_tiny_sweep_writes_everything_and_resumes_without_retraining(tiny_dataset_dir, tmp_path):
  workdir = str(tmp_path / "sweep")
  args = ["--preset", "tiny", "--workdir", workdir, "--data-dir", tiny_dataset_dir]
  batch_size_sweep.main(args)
  for name in ("sweep_results.json", "sweep_report.md", "sweep_accuracy.png",
               "sweep_tradeoff.png", "sweep_tsne.png"):
    assert os.path.exists(os.path.join(workdir, name)), name
  with open(os.path.join(workdir, "sweep_results.json")) as f:
    results = json.load(f)
  assert set(results["aggregate"]) == {"16", "32"}
  assert results["meta"]["steps"] == {"16": 594 // 16, "32": 594 // 32}
  report = open(os.path.join(workdir, "sweep_report.md")).read()
  assert "Does the trade-off appear?" in report and "Verdict:" in report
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


def test_bad_sweep_arguments(tmp_path):
  with pytest.raises(SystemExit, match="Unknown preset 'huge'"):
    batch_size_sweep.main(["--preset", "huge", "--workdir", str(tmp_path)])
  with pytest.raises(SystemExit):
    batch_size_sweep.main(["--preset", "tiny", "--workdir", str(tmp_path), "--batch-sizes", "0,16"])


def _agg(within, across):
  """Hand-made aggregates: one seed per batch size."""
  sizes = (16, 32, 64, 128, 256)
  agg = {}
  for bs, w, a in zip(sizes, within, across):
    m = {}
    for setting in ("unseen_grasps", "unseen_tools"):
      m[f"{setting}/within"], m[f"{setting}/across"] = (w, 0, 1), (a, 0, 1)
    m["unseen_grasps/mixing_z"] = (0.9, 0, 1)
    m["unseen_grasps/modality_gap_z"] = (0.1, 0, 1)
    m["unseen_grasps/tool_purity_h"] = (w, 0, 1)
    agg[bs] = m
  return agg


def test_verdict_reads_the_figures():
  paper_like = sweep.verdict(_agg([60, 70, 75, 80, 85], [80, 82, 84, 83, 57]))
  assert "rises" in paper_like[0] and "falls at the largest batch" in paper_like[0]
  assert paper_like[-1].startswith("Verdict: the paper's trade-off appears")
  flat = sweep.verdict(_agg([70, 70, 70, 70, 70], [60, 60, 60, 60, 61]))
  assert "does not clearly rise" in flat[0] and "does not fall" in flat[0]
  assert flat[-1] == "Verdict: the paper's trade-off does not appear on this data."
  half = _agg([70, 68, 66, 64, 60], [60, 60, 60, 60, 50])
  half[256]["unseen_grasps/mixing_z"] = (0.6, 0, 1)
  lines = sweep.verdict(half)
  assert "lose their alignment" in lines[2]
  assert lines[-1].startswith("Verdict: only half of the paper's trade-off appears")
