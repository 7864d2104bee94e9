"""Every command a tool prints for the user to run next is one that works: each test
takes the printed line (a `next:` hint, a rebuild command, `Build it:`, the length an
extended run needs) and runs it as printed, in-process, on a tiny case."""

from __future__ import annotations

import glob
import json
import os
import shlex

import pytest

from cttp_jax.cli import evaluate as evaluate_cli
from cttp_jax.cli import t3_train as t3_cli
from cttp_jax.cli import train as train_cli
from cttp_jax.configs import loader
from cttp_jax.data import dataset as dataset_lib
from data_prep import cli as data_cli
from tests.cttp_jax.training.test_faults import copy_dataset

TINY = loader.config_path("tiny")
COMMANDS = {"cttp-train": train_cli.main, "cttp-t3-train": t3_cli.main,
            "cttp-eval": evaluate_cli.main, "cttp-data": data_cli.main}


def run_hint(command: str, **replace):
  """Runs a printed command line (its program's main, in-process); `replace` fills its
  placeholders (DIR=...). Returns what main returns."""
  argv = shlex.split(command)
  argv = [replace.get(a, a) for a in argv]
  return COMMANDS[argv[0]](argv[1:])


def hint_after(text: str, marker: str) -> str:
  """The command on the line of `text` that holds `marker`, after it."""
  line, = [l for l in text.splitlines() if marker in l]
  return line.split(marker, 1)[1].strip()


def test_the_rebuild_hint_of_a_damaged_dataset_rebuilds_it(tiny_dataset_dir, tmp_path, capsys):
  """A chunk overwritten inside the train shard: training names the rebuild command;
  running it replaces the damaged dataset (it once said 'Already built ... reused as it
  is', then ended in a Riegeli traceback), and the training then runs."""
  data_dir = str(tmp_path / "data")
  version = copy_dataset(tiny_dataset_dir, data_dir)
  shard, = glob.glob(os.path.join(version, "*-train.array_record-*"))
  with open(shard, "r+b") as f:
    f.seek(os.path.getsize(shard) // 3)
    f.write(bytes(range(256)) * 4)
  argv = [f"--config={TINY}", f"--data-dir={data_dir}", f"--workdir={tmp_path / 'run'}",
          "--config.train.num_examples=32"]
  with pytest.raises(SystemExit):
    train_cli.main(argv)
  command = hint_after(capsys.readouterr().err, "rebuild it: ")
  assert command == f"cttp-data build synthetic --config tiny --data-dir {data_dir}"
  run_hint(command + " --workers 1")  # One process: the test machine's cores are shared.
  out = capsys.readouterr().out
  assert f"synthetic_touch/tiny 2.0.0 at {version} is damaged (split 'train' shard {shard}: " \
         "damaged (Corrupted" in out and "building it again" in out
  assert "Already built" not in out and "normalisation (train)" in out
  assert os.listdir(os.path.dirname(version)) == ["2.0.0"]  # The damaged copy is gone.
  dataset_lib.open_dataset(data_dir)
  summary = train_cli.main(argv)
  assert summary["steps"] == 2
  # A sound dataset is reused as it is.
  run_hint(command + " --workers 1")
  assert "Already built" in capsys.readouterr().out


def test_simulate_raw_then_its_build_hint_and_the_touch2touch_rebuild_hint(tmp_path, capsys):
  """simulate-raw's `Build it:` line (its DIR filled in) builds the tree, without the
  warnings comparing simulated files with the lab's published statistics (it printed
  six `WARNING:root:` lines); a damaged touch2touch build names a rebuild command with
  the manual dir and resolution, which rebuilds it."""
  pytest.importorskip("torch")
  raw, data_dir = str(tmp_path / "raw"), str(tmp_path / "tfds")
  data_cli.main(["simulate-raw", "--config", "tiny", "--out", raw, "--tools",
                 "pattern_01_2_lines_angle_1,pattern_37,pattern_35", "--grasps", "12"])
  command = hint_after(capsys.readouterr().out, "Build it: ")
  assert command == (f"cttp-data build touch2touch --manual-dir {raw} --data-dir DIR "
                     "--resolution tiny")
  with _no_warnings():
    run_hint(command + " --workers 1", DIR=data_dir)
  out = capsys.readouterr().out
  assert "Found 3 tools" in out and "normalisation (train)" in out
  ds = dataset_lib.open_dataset(data_dir)
  shard, = glob.glob(os.path.join(ds.directory, "*-train.array_record-*"))
  os.truncate(shard, os.path.getsize(shard) // 2)
  with pytest.raises(dataset_lib.DatasetError) as error:
    dataset_lib.open_dataset(data_dir)
  rebuild = str(error.value).split("rebuild it: ", 1)[1]
  assert rebuild == (f"cttp-data build touch2touch --manual-dir {raw} --data-dir {data_dir} "
                     "--resolution tiny")
  run_hint(rebuild + " --workers 1")
  assert "is damaged" in capsys.readouterr().out
  assert dataset_lib.open_dataset(data_dir).num_examples("train") == ds.num_examples("train")


class _no_warnings:
  """Fails on any DataWarning (the data side's warnings) raised inside."""

  def __enter__(self):
    import warnings  # pylint: disable=g-import-not-at-top
    self._catch = warnings.catch_warnings(record=True)
    self._log = self._catch.__enter__()
    warnings.simplefilter("always")
    return self

  def __exit__(self, *exc):
    from data_prep import data_warnings  # pylint: disable=g-import-not-at-top
    self._catch.__exit__(*exc)
    found = [str(w.message) for w in self._log if issubclass(w.category, data_warnings.DataWarning)]
    assert not found, found
    return False


def test_a_t3_run_given_to_a_cttp_command_names_cttp_eval(tmp_path):
  """cttp-embed / cttp-export read CTTP runs; a T3 run's error names the command that
  evaluates it (tested above) instead of ending in KeyError: 'encoder'."""
  from cttp_jax import inference  # pylint: disable=g-import-not-at-top
  config = loader.load_config("t3:size=tiny")
  workdir = tmp_path / "t3"
  workdir.mkdir()
  (workdir / "config.json").write_text(json.dumps(config.to_dict()))
  with pytest.raises(ValueError, match=rf"{workdir} is a T3 run \(cttp-t3-train\), not a CTTP "
                     rf"one; evaluate its backbone with cttp-eval --workdir {workdir}$"):
    inference.load_run(str(workdir))
