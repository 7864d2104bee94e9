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
  assert "## `" in open(tmp_path / "td" / "transfer_report.md").read()
