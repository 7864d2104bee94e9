"""cttp-train's command line: --config SPEC and --config.a.b=value, one-line errors, a run."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from cttp_jax.cli import train as cttp_train
from cttp_jax.configs import loader
from tests import paths

REPO = paths.REPO
TINY = loader.config_path("tiny")

# The tiny config behind a file that takes an argument, as load_config passes it.
_TINY_WITH_ARG = '''
from cttp_jax.configs import loader
from cttp_jax.configs import tiny


def get_config(arg=None):
  a = loader.parse_arg(arg, batch_size=16)
  c = tiny.get_config()
  c.train.global_batch_size = a.batch_size
  return c
'''


def _error(argv, capsys) -> str:
  """The one line cttp-train prints for argv, which must end it with exit status 2."""
  with pytest.raises(SystemExit) as exit_info:
    cttp_train.main(argv)
  assert exit_info.value.code == 2
  out = capsys.readouterr()
  lines = out.err.splitlines()
  assert len(lines) == 1 and lines[0].startswith("cttp-train: error: "), out.err
  assert not out.out
  return lines[0][len("cttp-train: error: "):]


def test_bad_overrides_are_one_line_errors(tmp_path, capsys):
  base = ["--config", TINY, "--workdir", str(tmp_path / "run")]
  assert _error(base + ["--config.loss.temperature=warm"], capsys) == (
      "config field 'loss.temperature': expected a float, got 'warm'")
  assert "no field 'bogus' here; known: " in _error(base + ["--config.train.bogus=1"], capsys)
  assert _error(base + ["--config.train.num_examples", "5"], capsys) == (
      "--config.train.num_examples: expected --config.train.num_examples=value")
  assert not (tmp_path / "run").exists()


def test_unknown_and_missing_arguments_are_one_line_errors(tmp_path, capsys):
  workdir = ["--workdir", str(tmp_path)]
  assert _error(["--config", TINY, *workdir, "--bogus"], capsys) == (
      "unrecognized argument '--bogus'")
  assert _error(["--config", TINY, *workdir, "extra"], capsys) == (
      "unrecognized argument 'extra'")
  assert "required: --config" in _error(workdir, capsys)
  missing = str(tmp_path / "nope.py")
  assert _error(["--config", missing, *workdir], capsys) == (
      f"config file {missing!r} does not exist")


def test_config_argument_goes_to_the_config_file(tiny_dataset_dir, tmp_path, capsys):
  config = tmp_path / "tiny_with_arg.py"
  config.write_text(_TINY_WITH_ARG)
  base = ["--data-dir", tiny_dataset_dir, "--workdir", str(tmp_path / "run")]
  # The file's parse_arg sees the argument: it names its own keys.
  assert "config argument 'bogus' is not known; known: batch_size" in _error(
      [f"--config={config}:bogus=1", *base], capsys)
  # The argument reaches the config, as an int, in both spellings of --config;
  # train's own check then refuses the batch, in one line.
  for spelling in ([f"--config={config}:batch_size=999"], ["--config", f"{config}:batch_size=999"]):
    message = _error([*spelling, *base], capsys)
    assert message.startswith("Training would run 0 steps") and "batch 999" in message
  # A field override applies after the argument.
  message = _error([f"--config={config}:batch_size=999", "--config.train.global_batch_size=998",
                    *base], capsys)
  assert "batch 998" in message


def test_config_file_mistakes_are_one_line_errors(tmp_path, capsys):
  """A syntax error and a misspelt field (which ml_collections would add silently, so the
  run would train at the default) end in one line, before anything is written."""
  workdir = str(tmp_path / "run")
  broken = tmp_path / "broken.py"
  broken.write_text("from cttp_jax.configs import tiny\ndef get_config(:\n  return tiny.get_config()\n")
  assert _error(["--config", str(broken), "--workdir", workdir], capsys).startswith(
      f"config file {str(broken)!r} is not valid Python: {broken}, line 2: ")
  typo = tmp_path / "typo.py"
  typo.write_text("from cttp_jax.configs import tiny\n\n\ndef get_config():\n"
                  "  c = tiny.get_config()\n  c.loss.temprature = 0.1\n  return c\n")
  assert _error(["--config", str(typo), "--workdir", workdir], capsys) == (
      f"config file {str(typo)!r} sets config.loss.temprature, which is not a known field; "
      "did you mean config.loss.temperature?")
  assert not os.path.exists(workdir)


def test_a_config_of_the_other_trainer_names_it(tmp_path, capsys):
  """cttp-train's --help lists CTTP presets only, and a T3 config given to it (or a CTTP
  one to cttp-t3-train) is one line naming the command that trains it."""
  from cttp_jax.cli import t3_train as t3_cli  # pylint: disable=g-import-not-at-top
  workdir = str(tmp_path / "run")
  assert _error(["--config", "t3", "--workdir", workdir], capsys) == (
      "config file 't3' is a T3 config (it has config.pretraining); train it with cttp-t3-train")
  with pytest.raises(SystemExit):
    t3_cli.main(["--config", "tiny", "--workdir", workdir])
  assert capsys.readouterr().err == ("cttp-t3-train: error: config file 'tiny' is a CTTP "
                                     "config (it lacks config.pretraining); train it with "
                                     "cttp-train\n")
  helps = {}
  for module in ("train", "t3_train"):
    helps[module] = subprocess.run([sys.executable, "-m", f"cttp_jax.cli.{module}", "--help"],
                                   cwd=REPO, capture_output=True, text=True, check=True).stdout
  presets = lambda text: [line.split()[0] for line in text.split("--config NAME):\n")[1].splitlines()
                          if line.startswith("  ") and not line.startswith("   ")]
  assert "t3" not in presets(helps["train"]) and "tiny" in presets(helps["train"])
  assert presets(helps["t3_train"]) == ["t3"]
  assert not os.path.exists(workdir)


def test_missing_dataset_is_a_one_line_error(tmp_path, capsys):
  missing = str(tmp_path / "no_data")
  assert _error(["--config", TINY, "--data-dir", missing, "--workdir", str(tmp_path / "r")],
                capsys) == f"Dataset directory {missing} does not exist"


def test_help_documents_the_config_spec():
  out = subprocess.run([sys.executable, "-m", "cttp_jax.cli.train", "--help"], cwd=REPO,
                       capture_output=True, text=True, check=True).stdout
  assert "path/to/config.py[:key=value,...]" in out and "--config.a.b=value" in out


def test_a_tiny_run_through_the_command_line(tiny_dataset_dir, tmp_path, capsys):
  workdir = str(tmp_path / "run")
  summary = cttp_train.main([f"--config={TINY}", f"--data-dir={tiny_dataset_dir}",
                             f"--workdir={workdir}", "--config.train.num_examples=48",
                             "--config.loss.temperature=0.2"])
  assert summary["steps"] == 3 and summary["start_step"] == 0
  assert set(summary["retrieval"]) >= {"h", "z", "split", "step"}
  out = capsys.readouterr().out
  assert out.startswith("cttp-train: 3 steps; final loss ") and "R@1" in out
  assert out.strip().endswith(f"next: cttp-eval --workdir {workdir}")
  assert len(out.strip().splitlines()) <= 6  # A few lines, not the whole JSON.
  with open(os.path.join(workdir, cttp_train.SUMMARY_FILE)) as f:
    assert json.load(f) == json.loads(json.dumps(summary))
  assert os.path.getsize(os.path.join(workdir, "learning_curves.png")) > 0
  with open(os.path.join(workdir, "config.json")) as f:
    saved = json.load(f)
  assert saved["loss"]["temperature"] == 0.2 and saved["data"]["dir"] == tiny_dataset_dir


def test_retrieval_line_names_every_pair_of_three_sensors():
  """The summary's retrieval line from pair_retrieval on three sensors' retrieval: all six
  directions, the Bubble-GelSlim pair equal to cross_sensor_retrieval's."""
  import numpy as np  # pylint: disable=g-import-not-at-top
  from cttp_jax.evaluation.evaluators import retrieval as retrieval_eval  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(0)
  shared = rng.normal(size=(40, 8))
  feats = {s: {"z": shared + rng.normal(scale=1.0, size=shared.shape)}
           for s in ("bubble", "gelslim", "digit")}
  z = retrieval_eval.retrieval_directions({s: f["z"] for s, f in feats.items()},
                                          gallery_size=32, seed=0)
  pairs = cttp_train.pair_retrieval(z, list(feats))
  assert pairs["sensors"] == ["bubble", "gelslim", "digit"] and pairs["gallery_size"] == 32
  assert list(pairs["R@1"]) == ["bubble->gelslim", "gelslim->bubble", "bubble->digit",
                                "digit->bubble", "gelslim->digit", "digit->gelslim"]
  direct = retrieval_eval.cross_sensor_retrieval(feats["bubble"]["z"], feats["gelslim"]["z"],
                                          gallery_size=32, seed=0)
  assert pairs["R@1"]["bubble->gelslim"] == direct["B->G"]["R@1"]
  summary = {"workdir": "/runs/tiny3", "steps": 20, "start_step": 0, "final_loss": 3.2,
             "wall_s": 9.0, "retrieval": {"step": 20, "split": "unseen_grasps_test",
                                          "z": direct, "pairs": pairs}}
  text = cttp_train.summary_text("cttp-train", summary)
  lines = text.splitlines()
  at = lines.index("  cross-sensor retrieval on z (unseen grasps):")
  f = {d: f"{d} R@1 {100 * v:.1f}%" for d, v in pairs["R@1"].items()}
  assert lines[at + 1:at + 4] == [  # One line per pair of sensors.
      f"    {f['bubble->gelslim']}, {f['gelslim->bubble']}",
      f"    {f['bubble->digit']}, {f['digit->bubble']}",
      f"    {f['gelslim->digit']}, {f['digit->gelslim']}"], text
  two = dict(summary, retrieval=dict(summary["retrieval"], pairs=cttp_train.pair_retrieval(
      z, ["bubble", "gelslim"])))
  assert (f"  cross-sensor retrieval on z (unseen grasps): {f['bubble->gelslim']}, "
          f"{f['gelslim->bubble']}") in cttp_train.summary_text("cttp-train", two).splitlines()


def test_summary_counts_in_the_singular_too():
  summary = {"workdir": "/runs/x", "steps": 1, "start_step": 0, "final_loss": 2.0, "wall_s": 1.0}
  assert cttp_train.summary_text("cttp-train", summary).startswith(
      "cttp-train: 1 step; final loss 2.0000")
  finished = dict(summary, start_step=1)
  assert "nothing to do: finished at 1 step;" in cttp_train.summary_text("cttp-train", finished)


def test_retrieval_line_of_a_summary_without_pairs():
  """A summary written before the pairs were kept still shows its two directions."""
  old = {"z": {"B->G": {"R@1": 0.25}, "G->B": {"R@1": 0.5}, "gallery_size": 32}}
  assert cttp_train.retrieval_lines(old) == [
      "  cross-sensor retrieval on z (unseen grasps): B->G R@1 25.0%, G->B R@1 50.0%"]


def test_a_preset_name_is_a_config(tmp_path):
  from cttp_jax.configs import loader  # pylint: disable=g-import-not-at-top
  assert loader.load_config("tiny") == loader.load_config(TINY)
  assert loader.load_config("tiny:batch_size=32").train.global_batch_size == 32
  out = subprocess.run([sys.executable, "-m", "cttp_jax.cli.train", "--help"], cwd=REPO,
                       capture_output=True, text=True, check=True).stdout
  assert "tiny         Tiny: a seconds-long CTTP run" in out
