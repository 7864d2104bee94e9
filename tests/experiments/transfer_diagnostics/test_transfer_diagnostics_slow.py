"""experiments/transfer_diagnostics on a tiny run (the slow tier)."""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.slow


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
  text = open(tmp_path / "td" / "transfer_report.md").read()
  assert "## `" in text
  assert found["curves"] == {} and not (tmp_path / "td" / "transfer_curves.png").exists()


def test_transfer_diagnostics_read_back_a_runs_learning_curves(tiny_dataset_dir, tmp_path):
  """A run that logged validation curves: the results carry them as metrics.jsonl has them,
  and the report shows their plot."""
  from cttp_jax.configs import tiny  # pylint: disable=g-import-not-at-top
  from cttp_jax.rundir import metrics_writer  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import cttp  # pylint: disable=g-import-not-at-top
  from experiments.transfer_diagnostics import run as transfer  # pylint: disable=g-import-not-at-top
  config = tiny.get_config("num_examples=32")
  config.data.dir = tiny_dataset_dir
  config.train_evals.names = ("knn", "retrieval", "alignment")
  run_dir = str(tmp_path / "run")
  cttp.train(config, run_dir)
  logged = [m for m in metrics_writer.read_metrics(run_dir) if "eval/unseen_tools/alignment_z" in m]
  assert logged
  transfer.main(["--runs", run_dir, "--workdir", str(tmp_path / "td")])
  found = json.load(open(tmp_path / "td" / "transfer_results.json"))["runs"][0]
  assert found["curves"]["unseen_tools/alignment_z"] == [
      [m["step"], pytest.approx(m["eval/unseen_tools/alignment_z"])] for m in logged]
  assert (tmp_path / "td" / "transfer_curves.png").exists()
  assert "transfer_curves.png" in open(tmp_path / "td" / "transfer_report.md").read()
