"""The printed next commands that need a trained run (the slow tier): each is run as
printed, in-process, on a tiny case."""

from __future__ import annotations

import json
import os
import shlex

import pytest

from cttp_jax.cli import t3_train as t3_cli
from cttp_jax.cli import train as train_cli
from tests.cttp_jax.cli.test_hints import TINY, hint_after, run_hint

pytestmark = pytest.mark.slow


def test_the_next_hint_of_cttp_train_evaluates_the_run(tiny_dataset_dir, tmp_path, capsys):
  workdir = str(tmp_path / "run")
  train_cli.main([f"--config={TINY}", f"--data-dir={tiny_dataset_dir}", f"--workdir={workdir}",
                  "--config.train.num_examples=32"])
  command = hint_after(capsys.readouterr().out, "next: ")
  assert command == f"cttp-eval --workdir {workdir}"
  variants = run_hint(command)
  assert "CTTP" in variants and "classification" in variants["CTTP"]


def test_the_next_hint_of_cttp_t3_train_evaluates_the_backbone(tiny_dataset_dir, tmp_path,
                                                               capsys):
  """cttp-eval on a T3 run evaluates its backbone with config.evals (those of the CTTP
  config of its size); it once ended in KeyError: 'encoder'."""
  workdir = str(tmp_path / "t3")
  t3_cli.main(["--config=t3:size=tiny,image_size=16,mode=mae", f"--data-dir={tiny_dataset_dir}",
               f"--workdir={workdir}", "--config.pretraining.num_classes=12"])
  command = hint_after(capsys.readouterr().out, "next: ")
  assert command == f"cttp-eval --workdir {workdir}"
  variants = run_hint(command)
  assert list(variants) == ["T3 PT"] and variants["T3 PT"]["bn_stats"] == "none"
  assert "classification" in variants["T3 PT"] and "retrieval" in variants["T3 PT"]
  out = capsys.readouterr().out
  assert out.startswith("T3 PT: classification unseen grasps within ")
  with open(os.path.join(workdir, "eval", "results.json")) as f:
    assert json.load(f)["T3 PT"]["method"] == "T3 PT"


def test_the_original_command_after_extend_keeps_the_run_and_names_its_length(
    tiny_dataset_dir, tmp_path, capsys):
  """After --extend, rerunning the original command (a shorter length) ends in one line
  naming the length the run was extended to, and leaves the run as it is (it once set
  it aside, suggesting --reuse-stale, and trained afresh); that length's command then
  finds the run finished."""
  workdir = str(tmp_path / "run")
  base = [f"--config={TINY}", f"--data-dir={tiny_dataset_dir}", f"--workdir={workdir}"]
  train_cli.main(base + ["--config.train.num_examples=32"])
  train_cli.main(base + ["--config.train.num_examples=64", "--extend"])
  capsys.readouterr()
  with pytest.raises(SystemExit) as exit_info:
    train_cli.main(base + ["--config.train.num_examples=32"])
  assert exit_info.value.code == 2
  line, = capsys.readouterr().err.splitlines()
  assert line.startswith(f"cttp-train: error: {workdir} was extended with --extend "
                         "(provenance.json), so its length is not this command's "
                         "(train.num_examples: 64 -> 32); to use it, rerun with its length: "
                         "--config.train.num_examples=64; to train this length afresh, use "
                         "another --workdir"), line  # No --extend: 32 is shorter.
  assert not os.path.exists(workdir + ".stale")
  overrides = hint_after(line, "rerun with its length: ").split(";")[0]
  again = run_hint(shlex.join(["cttp-train", *base]) + " " + overrides)
  assert (again["start_step"], again["steps"]) == (4, 4)
  assert "nothing to do: finished at 4 steps" in capsys.readouterr().out
