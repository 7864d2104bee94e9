"""The benchmarks' train-step script runs both frameworks (the slow tier; no timing asserted)."""

import os
import sys

import pytest

from tests import paths

pytest.importorskip("torch")  # The touch2touch / benchmarks extra.
sys.path.insert(0, os.path.join(paths.REPO, "benchmarks"))
import train_step  # pylint: disable=g-import-not-at-top,wrong-import-position

pytestmark = pytest.mark.slow


def test_train_step_benchmark_runs_both_frameworks():
  table = train_step.main(["--model", "demo", "--image", "16", "--batch", "4", "--steps", "1",
                           "--warmup", "0", "--repeats", "1", "--variants", "jax,torch-cl"])
  rows = {row["variant"]: row for row in table}
  assert set(rows) == {"jax", "torch-cl"}
  assert rows["torch-cl"]["ratio"] == 1.0 and rows["jax"]["ratio"] > 0
  assert all(row["page_faults"] >= 0 and row["step_ms"] > 0 for row in rows.values())
