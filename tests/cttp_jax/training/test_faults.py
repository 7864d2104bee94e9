"""Fault injection: each case of docs/training.md's reliability table, done for real
(a checkpoint damaged on disk, a shard cut short, two runs on one workdir, bad
config values, an unwritable directory), and the behaviour it must end in."""

from __future__ import annotations

import glob
import json
import os
import shutil
import socket
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from cttp_jax import inference
from cttp_jax.cli import evaluate as evaluate_cli
from cttp_jax.cli import train as train_cli
from cttp_jax.configs import tiny
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.rundir import checkpointing
from cttp_jax.rundir import metrics_writer
from cttp_jax.rundir import workdir_lock
from cttp_jax.training import cttp
from data_prep import cli as data_cli
from tests import paths

REPO = paths.REPO
TINY = os.path.join(REPO, "cttp_jax", "configs", "tiny.py")


def _config(data_dir):
  config = tiny.get_config()  # 20 steps, a checkpoint every 5, the last 2 kept (15, 20).
  config.data.dir = data_dir
  return config


@pytest.fixture(scope="module")
def finished_run(tiny_dataset_dir, tmp_path_factory):
  """An uninterrupted tiny run (checkpoints 15 and 20): the reference and the source
  of every damaged copy."""
  workdir = str(tmp_path_factory.mktemp("finished") / "run")
  cttp.train(_config(tiny_dataset_dir), workdir)
  return workdir


def _copy(run, tmp_path) -> str:
  target = str(tmp_path / "run")
  shutil.copytree(run, target)
  return target


def _params(workdir):
  params = inference.load_run(workdir).variables["params"]
  return {jax.tree_util.keystr(k): np.asarray(v)
          for k, v in jax.tree_util.tree_flatten_with_path(params)[0]}


def _assert_same_params(workdir, reference):
  want, got = _params(reference), _params(workdir)
  assert want.keys() == got.keys()
  for key in want:
    np.testing.assert_array_equal(got[key], want[key], err_msg=key)


def _halve(path):
  os.truncate(path, os.path.getsize(path) // 2)


def _one_line_error(capsys, prog, main, argv) -> str:
  """Runs a command's main in-process; it must end in exactly one `prog: error:` line."""
  with pytest.raises(SystemExit) as exit_info:
    main(argv)
  assert exit_info.value.code == 2
  err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
  assert len(err) == 1 and err[0].startswith(f"{prog}: error: "), err
  return err[0]


# ---- damaged checkpoints ----

def test_deleted_metadata_falls_back_to_the_previous_checkpoint(finished_run, tiny_dataset_dir,
                                                               tmp_path):
  workdir = _copy(finished_run, tmp_path)
  os.remove(os.path.join(workdir, "checkpoints", "20", "state", "_METADATA"))
  with pytest.warns(checkpointing.DamagedCheckpointWarning,
                    match=r"step 20: .*20/state/_METADATA: missing; moved to .*20\.corrupt\. "
                          r"Using step 15"):
    summary = cttp.train(_config(tiny_dataset_dir), workdir)
  assert summary["start_step"] == 15 and summary["steps"] == 20
  assert sorted(os.listdir(os.path.join(workdir, "checkpoints"))) == ["15", "20", "20.corrupt"]
  _assert_same_params(workdir, finished_run)  # Bit-identical to the uninterrupted run.
  assert [m["step"] for m in metrics_writer.read_metrics(workdir)] == [5, 10, 15, 20]


def test_halved_data_files_fall_back_naming_the_file(finished_run, tiny_dataset_dir, tmp_path):
  workdir = _copy(finished_run, tmp_path)
  step_dir = os.path.join(workdir, "checkpoints", "20")
  for path in glob.glob(os.path.join(step_dir, "state", "**", "d", "*"), recursive=True):
    _halve(path)
  with pytest.warns(checkpointing.DamagedCheckpointWarning,
                    match=r"step 20: restore failed: .*20/state/.*Using step 15.*moved aside"):
    summary = cttp.train(_config(tiny_dataset_dir), workdir)
  assert summary["start_step"] == 15
  assert os.path.isdir(step_dir + ".corrupt")
  _assert_same_params(workdir, finished_run)


def test_no_good_checkpoint_lists_every_one_tried(finished_run, tiny_dataset_dir, tmp_path,
                                                  capsys):
  workdir = _copy(finished_run, tmp_path)
  for step in ("15", "20"):
    os.remove(os.path.join(workdir, "checkpoints", step, "_CHECKPOINT_METADATA"))
  line = _one_line_error(capsys, "cttp-train", train_cli.main,
                         [f"--config={TINY}", f"--data-dir={tiny_dataset_dir}",
                          f"--workdir={workdir}"])
  assert "no checkpoint can be restored" in line
  assert "step 20: " in line and "step 15: " in line and "_CHECKPOINT_METADATA: missing" in line
  # Moved aside, never deleted.
  assert sorted(os.listdir(os.path.join(workdir, "checkpoints"))) == ["15.corrupt", "20.corrupt"]


def test_loading_a_run_skips_a_damaged_checkpoint_and_leaves_it(finished_run, tmp_path):
  workdir = _copy(finished_run, tmp_path)
  os.remove(os.path.join(workdir, "checkpoints", "20", "state", "manifest.ocdbt"))
  with pytest.warns(checkpointing.DamagedCheckpointWarning, match="Using step 15"):
    encoder = inference.load_run(workdir)
  assert encoder.step == 15
  assert sorted(os.listdir(os.path.join(workdir, "checkpoints"))) == ["15", "20"]  # Read-only.


def test_a_changed_config_is_still_refused_not_taken_for_damage(finished_run, tiny_dataset_dir,
                                                                tmp_path):
  workdir = _copy(finished_run, tmp_path)
  config = _config(tiny_dataset_dir)
  config.optim.learning_rate = 1e-3
  with pytest.raises(checkpointing.ConfigMismatch, match="optim.learning_rate: 0.0003 -> 0.001"):
    cttp.train(config, workdir)
  assert sorted(os.listdir(os.path.join(workdir, "checkpoints"))) == ["15", "20"]


# ---- the workdir lock ----

def _hold_lock_in_another_process(workdir):
  code = ("import sys, time; from cttp_jax.rundir import workdir_lock\n"
          "with workdir_lock.hold(sys.argv[1]):\n  print('held', flush=True); time.sleep(120)")
  proc = subprocess.Popen([sys.executable, "-c", code, workdir], cwd=REPO,
                          stdout=subprocess.PIPE, text=True)
  assert proc.stdout.readline().strip() == "held"
  return proc


def test_a_second_run_on_a_locked_workdir_fails_at_once(tiny_dataset_dir, tmp_path, capsys):
  workdir = str(tmp_path / "run")
  holder = _hold_lock_in_another_process(workdir)
  try:
    start = time.perf_counter()
    line = _one_line_error(capsys, "cttp-train", train_cli.main,
                           [f"--config={TINY}", f"--data-dir={tiny_dataset_dir}",
                            f"--workdir={workdir}"])
    assert time.perf_counter() - start < 20  # Before any data is preprocessed.
  finally:
    holder.kill()
    holder.wait()
  assert f"is in use by another run: PID {holder.pid} on " in line
  assert os.listdir(workdir) == [workdir_lock.LOCK_FILE]  # Nothing written.


def test_a_lock_left_by_a_dead_process_is_taken_over(tmp_path):
  workdir = str(tmp_path / "run")
  holder = _hold_lock_in_another_process(workdir)
  holder.kill()  # SIGKILL: its record stays in the lock file, the kernel drops its flock.
  holder.wait()
  with pytest.warns(workdir_lock.StaleLockWarning,
                    match=rf"taking over the lock left by PID {holder.pid} .*no longer running"):
    with workdir_lock.hold(workdir):
      with open(os.path.join(workdir, workdir_lock.LOCK_FILE)) as f:
        assert json.load(f)["pid"] == os.getpid()
  with open(os.path.join(workdir, workdir_lock.LOCK_FILE)) as f:
    assert not f.read()  # Released cleanly: no holder left behind.


def test_console_warnings_are_one_line_in_the_commands_name(tiny_dataset_dir, tmp_path):
  """A console command prints a warning as `prog: warning: message` (once Python's
  `file.py:line: StaleLockWarning:` and the source line); here the stale-lock one of
  cttp-train (then its error) and a DataWarning of cttp-data."""
  workdir = tmp_path / "run"
  workdir.mkdir()
  dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                        capture_output=True, text=True, check=True)
  record = {"host": socket.gethostname(), "pid": int(dead.stdout), "started": "then",
            "command": "cttp-train ..."}
  (workdir / workdir_lock.LOCK_FILE).write_text(json.dumps(record))
  result = subprocess.run(_train_cmd(str(workdir), tiny_dataset_dir) + [
      "--config.train.global_batch_size=1024", "--config.train.num_examples=2048"],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
  assert result.returncode == 2
  warning, error = result.stderr.strip().splitlines()
  assert warning == (f"cttp-train: warning: {workdir / workdir_lock.LOCK_FILE}: taking over the "
                     f"lock left by PID {record['pid']} on {record['host']}, started then "
                     "(cttp-train ...), which is no longer running"), result.stderr
  assert error.startswith("cttp-train: error: config.train.global_batch_size is 1024")
  pytest.importorskip("torch")  # build touch2touch reads .pt files.
  raw = tmp_path / "raw"
  (raw / "train" / "bubbles" / "data" / "not_a_tool").mkdir(parents=True)
  result = subprocess.run([sys.executable, "-m", "data_prep.cli", "build", "touch2touch",
                           "--manual-dir", str(raw), "--data-dir", str(tmp_path / "tfds")],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
  lines = result.stderr.strip().splitlines()
  assert lines[0] == (f"cttp-data: warning: Ignoring {raw}/train/bubbles/data/not_a_tool: not a "
                      "bubble_style_transfer_dataset_bubbles_<tool> folder"), result.stderr
  assert lines[-1].startswith("cttp-data: error: ") and len(lines) == 2, result.stderr


def test_importing_the_packages_leaves_warnings_alone():
  """The warning format is a console entry's process setting, not an import's."""
  code = ("import warnings; before = warnings.showwarning; import cttp_jax, data_prep, "
          "experiments; from cttp_jax.cli import train, evaluate, t3_train; "
          "from data_prep import cli; import experiments.common; "
          "print(warnings.showwarning is before)")
  out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                       check=True).stdout
  assert out.strip() == "True"


def test_a_foreign_warning_keeps_its_category_and_place(capsys):
  import warnings  # pylint: disable=g-import-not-at-top
  from data_prep import data_warnings  # pylint: disable=g-import-not-at-top
  before = warnings.showwarning
  try:
    data_warnings.show_as("prog")
    warnings.showwarning("odd", RuntimeWarning, "/x/lib.py", 7)
    warnings.showwarning("ours", checkpointing.DamagedCheckpointWarning, "/x/c.py", 9)
  finally:
    warnings.showwarning = before
  assert capsys.readouterr().err == ("prog: warning: odd [RuntimeWarning, lib.py:7]\n"
                                     "prog: warning: ours\n")


def _train_cmd(workdir, data_dir, config=TINY):
  return [sys.executable, "-m", "cttp_jax.cli.train", f"--config={config}",
          f"--data-dir={data_dir}", f"--workdir={workdir}"]


# ---- damaged datasets ----

def copy_dataset(tiny_dataset_dir: str, target: str) -> str:
  """A copy of the tiny dataset in data dir `target`, in TFDS's <name>/<config>/<version>
  layout (where a rebuild writes); returns its version directory."""
  version = os.path.join(target, *tiny_dataset_dir.split(os.sep)[-3:])
  shutil.copytree(tiny_dataset_dir, version)
  return version


@pytest.fixture
def damaged_dataset(tiny_dataset_dir, tmp_path):
  """A copy of the tiny dataset whose train shard is cut to half: (its data dir, shard)."""
  copy = str(tmp_path / "data")
  shard, = glob.glob(os.path.join(copy_dataset(tiny_dataset_dir, copy), "*-train.array_record-*"))
  _halve(shard)
  return copy, shard


def test_a_halved_shard_is_named_before_training(damaged_dataset, tmp_path, capsys):
  data_dir, shard = damaged_dataset
  workdir = str(tmp_path / "run")
  line = _one_line_error(capsys, "cttp-train", train_cli.main,
                         [f"--config={TINY}", f"--data-dir={data_dir}", f"--workdir={workdir}"])
  assert f"damaged dataset: split 'train' shard {shard}: unreadable array_record file" in line
  assert line.endswith(f"rebuild it: cttp-data build synthetic --config tiny --data-dir "
                       f"{data_dir}")  # How to rebuild it (tests/cttp_jax/cli/test_hints.py runs it).
  assert not os.path.exists(workdir)  # Nothing written.


def test_cttp_data_verify_reads_every_record(damaged_dataset, tiny_dataset_dir, tmp_path, capsys):
  data_cli.main(["verify", tiny_dataset_dir])
  assert "0 damaged" in capsys.readouterr().out
  data_dir, shard = damaged_dataset
  with pytest.raises(SystemExit, match=rf"cttp-data: error: damaged dataset: split 'train' "
                                       rf"shard {shard}"):
    data_cli.main(["verify", data_dir])
  # Damage inside a shard (a chunk overwritten) passes the cheap check of open_dataset
  # and is found by reading every record.
  inside = str(tmp_path / "inside")
  shutil.copytree(tiny_dataset_dir, inside)
  shard, = glob.glob(os.path.join(inside, "*-unseen_tools_val.array_record-*"))
  with open(shard, "r+b") as f:
    f.seek(os.path.getsize(shard) // 2)
    f.write(b"\0" * 100)
  dataset_lib.open_dataset(inside)
  with pytest.raises(SystemExit, match=r"split 'unseen_tools_val' shard .*: damaged \(Corrupted"):
    data_cli.main(["verify", inside])


def test_an_unwritable_data_dir_is_one_line(tmp_path, capsys):
  parent = tmp_path / "read_only"
  parent.mkdir()
  parent.chmod(0o500)
  target = str(parent / "data")
  if os.access(str(parent), os.W_OK):  # Root ignores permissions; /sys refuses even root.
    target = "/sys/cttp_test/data"
  with pytest.raises(SystemExit) as exit_info:
    data_cli.main(["build", "synthetic", "--config", "tiny", "--data-dir", target])
  assert str(exit_info.value).startswith(f"cttp-data: error: --data-dir {target}: cannot create")
  assert "Traceback" not in capsys.readouterr().err


# ---- evaluation records its inputs ----

def test_eval_on_another_dataset_warns_and_records_it(finished_run, tiny_dataset_dir, tmp_path,
                                                      capsys):
  workdir = _copy(finished_run, tmp_path)
  other = str(tmp_path / "other")
  shutil.copytree(tiny_dataset_dir, other)
  argv = ["--workdir", workdir, "--evals", "retrieval", "--bn-stats", ""]
  evaluate_cli.main(argv + ["--data-dir", other])
  err = capsys.readouterr().err
  assert (f"cttp-eval: warning: evaluating on {other} (synthetic_touch 2.0.0), not the dataset "
          f"the run was trained on ({tiny_dataset_dir})") in err
  with open(os.path.join(workdir, "eval", "results.json")) as f:
    inputs = json.load(f)["CTTP"]["inputs"]
  assert inputs["checkpoint_step"] == 20
  assert inputs["dataset"]["dir"] == other
  assert (inputs["dataset"]["name"], inputs["dataset"]["version"]) == ("synthetic_touch", "2.0.0")
  evaluate_cli.main(argv)  # The training dataset: no warning, the same fingerprint (same files).
  assert "warning" not in capsys.readouterr().err
  with open(os.path.join(workdir, "eval", "results.json")) as f:
    own = json.load(f)["CTTP"]["inputs"]["dataset"]
  assert own["dir"] == tiny_dataset_dir and own["fingerprint"] == inputs["dataset"]["fingerprint"]


# ---- errors, not tracebacks; the config checked before the data ----

@pytest.mark.parametrize("override,message", [
    ("loss.temperature=0", "config.loss.temperature must be > 0, got 0.0"),
    ("loss.temperature=2.0", "config.loss.temperature must be in [0.01, 1.0]"),
    ("loss.name=bogus", "config.loss.name must be one of nt_xent, clip_infonce, sigmoid, tool_cross_entropy, got 'bogus'"),
    ("train.log_every_steps=0", "config.train.log_every_steps must be positive, got 0"),
    ("model.bn_mode=mixed", "config.model.bn_mode must be one of per_sensor, joint"),
    ("optim.schedule=linear", "config.optim.schedule must be 'constant' or 'cosine'"),
    # NT-Xent on one pair has no negatives: its loss is 0 (a run once trained 320 steps so).
    ("train.global_batch_size=1", "config.train.global_batch_size is 1, but nt_xent contrasts "
                                  "each pair with the other pairs of its batch: it needs at "
                                  "least 2"),
])
def test_a_bad_config_value_is_one_line_naming_the_key(tiny_dataset_dir, tmp_path, capsys,
                                                       override, message):
  workdir = str(tmp_path / "run")
  line = _one_line_error(capsys, "cttp-train", train_cli.main,
                         [f"--config={TINY}", f"--data-dir={tiny_dataset_dir}",
                          f"--workdir={workdir}", f"--config.{override}"])
  assert message in line
  assert not os.path.exists(workdir)  # Refused before any file is written.


@pytest.mark.parametrize("overrides,message", [
    # One batch more than the train split (600 pairs) holds: the fix is named.
    (["train.global_batch_size=1024", "train.num_examples=2048"],
     "config.train.global_batch_size is 1024, more than the 600 pairs of split 'train' of "),
    # A sampler that cannot fill its batches (found from the split's labels): the
    # authors' six loaders hold 100 pairs each here.
    (["data.sampler.name=authors", "train.global_batch_size=128", "train.num_examples=256"],
     "the authors sampler needs a batch of 128 pairs of one finger and one third of the "
     "grasps"),
])
def test_inputs_that_cannot_train_leave_no_workdir(tiny_dataset_dir, tmp_path, capsys,
                                                   overrides, message):
  """Errors found with the data (not the config alone) end in one line too, and leave no
  half-written workdir (once, preprocessing.json and the lock file were left)."""
  workdir = tmp_path / "run"
  argv = [f"--config={TINY}", f"--data-dir={tiny_dataset_dir}", f"--workdir={workdir}"] + [
      f"--config.{o}" for o in overrides]

  def error_line() -> str:  # The last line: the sampler's check comes after preprocessing.
    with pytest.raises(SystemExit) as exit_info:
      train_cli.main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err.strip().splitlines()[-1]

  line = error_line()
  assert line.startswith("cttp-train: error: ") and message in line, line
  assert not workdir.exists()
  if "1024" in message:
    assert line.endswith("lower it to 600 or less (e.g. --config.train.global_batch_size=512) "
                         "or train on a larger dataset")
  # A workdir that was there before keeps what it held (its lock file emptied).
  workdir.mkdir()
  (workdir / "notes.txt").write_text("mine")
  assert message in error_line()
  assert sorted(os.listdir(workdir)) == [workdir_lock.LOCK_FILE, "notes.txt"]


def test_data_errors_are_one_line_and_debug_shows_the_traceback(tiny_dataset_dir, tmp_path,
                                                                capsys):
  argv = [f"--config={TINY}", f"--data-dir={tiny_dataset_dir}",
          f"--workdir={tmp_path / 'run'}", "--config.data.train_split=nosuch"]
  line = _one_line_error(capsys, "cttp-train", train_cli.main, argv)
  assert "dataset has no split 'nosuch'" in line
  missing = _one_line_error(capsys, "cttp-train", train_cli.main,
                            [f"--config={TINY}", f"--data-dir={tmp_path / 'absent'}",
                             f"--workdir={tmp_path / 'run'}"])
  assert f"Dataset directory {tmp_path / 'absent'} does not exist" in missing
  with pytest.raises(dataset_lib.DatasetError, match="no split 'nosuch'"):
    train_cli.main(argv + ["--debug"])


# ---- interrupts (SIGINT, SIGTERM) ----


def test_a_corrupted_chunk_is_one_line_naming_the_shard(tiny_dataset_dir, tmp_path, capsys):
  """Bytes overwritten inside the train shard pass the cheap check at open (the shard
  opens and holds its records) but fail Riegeli's chunk hash when read: cttp-train
  then ends in one line naming the shard and the rebuild command, not a traceback."""
  copy = str(tmp_path / "data")
  shard, = glob.glob(os.path.join(copy_dataset(tiny_dataset_dir, copy), "*-train.array_record-*"))
  with open(shard, "r+b") as f:
    f.seek(os.path.getsize(shard) // 3)
    f.write(bytes(range(256)) * 4)
  workdir = tmp_path / "run"
  with pytest.raises(SystemExit) as exit_info:
    train_cli.main([f"--config={TINY}", f"--data-dir={copy}", f"--workdir={workdir}"])
  assert exit_info.value.code == 2
  err = capsys.readouterr().err
  assert "Traceback" not in err
  line = err.strip().splitlines()[-1]  # After the preprocessing progress bar.
  assert line.startswith("cttp-train: error: ") and "damaged dataset" in line, line
  assert shard in line and line.endswith(
      f"rebuild it: cttp-data build synthetic --config tiny --data-dir {copy}"), line
  assert not workdir.exists()  # Found while preprocessing: nothing was written.
