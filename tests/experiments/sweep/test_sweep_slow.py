"""The batch-size sweep, the slow tier: the tiny preset with further arms."""

from __future__ import annotations

import json
import os

import pytest

from experiments.sweep import run as batch_size_sweep
from experiments import common

pytestmark = pytest.mark.slow


def test_tiny_sweep_with_arms_reports_each(tiny_dataset_dir, tmp_path, monkeypatch):
  """Further arms run into WORKDIR/arms/<name> and get their own section and verdicts;
  the paper protocol's table is in the report."""
  real_load = common.load_preset

  def with_arms(experiment, preset, prog):
    study = real_load(experiment, preset, prog)
    study.arms = (("steps", "tiny", "steps", (32,)), ("authors", "tiny", "examples", (16, 32)))
    study.batch_sizes = (16, 32)
    return study

  monkeypatch.setattr(common, "load_preset", with_arms)
  workdir = str(tmp_path / "sweep")
  batch_size_sweep.main(["--preset", "tiny", "--workdir", workdir, "--data-dir", tiny_dataset_dir])
  results = json.load(open(os.path.join(workdir, "sweep_results.json")))
  assert set(results["arms"]) == {"steps", "authors"}
  assert set(results["arms"]["authors"]["per_run"]) == {"16", "32"}
  assert os.path.isdir(os.path.join(workdir, "arms", "steps", "runs", "bs32_seed42_steps"))
  assert results["meta"]["arms"]["steps"]["steps"] == {"32": 594 // 128}  # Batch 128's steps.
  report = open(os.path.join(workdir, "sweep_report.md")).read()
  assert "## Arm `steps`: `tiny`, schedule 'steps'" in report and "## Arm `authors`" in report
  assert "## Under the paper's probe protocol" in report
