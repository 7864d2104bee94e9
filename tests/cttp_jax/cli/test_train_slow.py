"""cttp-train's command line, the slow tier: tiny runs through it (three sensors, --extend)."""

from __future__ import annotations

import json
import os

import jax
import numpy as np
import pytest

from cttp_jax import inference
from cttp_jax.cli import train as cttp_train
from tests.cttp_jax.cli.test_train import TINY

pytestmark = pytest.mark.slow


def test_three_sensor_run_reports_retrieval_of_every_sensor_pair(tiny3_dataset_dir, tmp_path,
                                                                  capsys):
  """tiny3: the end-of-training retrieval line names the DIGIT's pairs as well as the
  Bubble-GelSlim pair (it once showed only B->G and G->B)."""
  workdir = str(tmp_path / "run3")
  summary = cttp_train.main(["--config=tiny3", f"--data-dir={tiny3_dataset_dir}",
                             f"--workdir={workdir}", "--config.train.num_examples=48"])
  pairs = summary["retrieval"]["pairs"]
  assert pairs["sensors"] == ["bubble", "gelslim", "digit"]
  directions = [f"{a}->{b}" for a in pairs["sensors"] for b in pairs["sensors"] if a != b]
  assert sorted(pairs["R@1"]) == sorted(directions)
  # The Bubble-GelSlim pair is the retrieval evaluator's own figure.
  z = summary["retrieval"]["z"]
  assert pairs["R@1"]["bubble->gelslim"] == z["B->G"]["R@1"]
  assert pairs["R@1"]["gelslim->bubble"] == z["G->B"]["R@1"]
  out = capsys.readouterr().out
  for direction in directions:
    assert f"{direction} R@1 {100 * pairs['R@1'][direction]:.1f}%" in out, out


def test_extend_continues_a_finished_run_and_records_it(tiny_dataset_dir, tmp_path, capsys):
  """--extend: the same config with more examples resumes the finished run; without it a
  changed length is refused in one line and the run kept (an extended run is never set
  aside for its length: tests/cttp_jax/cli/test_hints_slow.py runs the line's command); another run whose
  length alone changed is set aside and trained afresh, the message naming --extend."""
  workdir = str(tmp_path / "run")
  base = [f"--config={TINY}", f"--data-dir={tiny_dataset_dir}", f"--workdir={workdir}"]
  first = cttp_train.main(base + ["--config.train.num_examples=32"])
  assert (first["start_step"], first["steps"]) == (0, 2)
  longer = cttp_train.main(base + ["--config.train.num_examples=64", "--extend"])
  assert (longer["start_step"], longer["steps"]) == (2, 4)
  assert "resumed at 2" in capsys.readouterr().out
  with open(os.path.join(workdir, "provenance.json")) as f:
    extended = json.load(f)["extended"]
  assert [(e["from_step"], e["to_step"]) for e in extended] == [(2, 4)]
  # Under the constant learning rate the continued run is the longer run, step for step
  # (the xlarge sweep's fixed-steps arm and convergence check rely on it).
  fresh = str(tmp_path / "fresh")
  cttp_train.main([*base[:2], f"--workdir={fresh}", "--config.train.num_examples=64"])
  continued, afresh = inference.load_run(workdir), inference.load_run(fresh)
  assert continued.step == afresh.step == 4
  for a, b in zip(*(jax.tree.leaves(e.variables) for e in (continued, afresh)), strict=True):
    np.testing.assert_array_equal(a, b)
  with pytest.raises(SystemExit):
    cttp_train.main(base + ["--config.train.num_examples=96"])  # No --extend.
  assert "add --extend" in capsys.readouterr().err and not os.path.exists(workdir + ".stale")
  other = str(tmp_path / "other")
  cttp_train.main([*base[:2], f"--workdir={other}", "--config.train.num_examples=32"])
  capsys.readouterr()
  again = cttp_train.main([*base[:2], f"--workdir={other}", "--config.train.num_examples=96"])
  assert again["start_step"] == 0 and os.path.isdir(other + ".stale")
  assert "pass --extend to continue a run for a new length" in capsys.readouterr().err
