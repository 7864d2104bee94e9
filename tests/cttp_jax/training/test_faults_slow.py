"""Fault injection, the slow tier: the cases of docs/training.md's reliability table that
train for real (two runs on one workdir, a T3 checkpoint fallback, an interrupt)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time

import jax
import numpy as np
import pytest

from cttp_jax.data import dataset as dataset_lib
from cttp_jax.rundir import checkpointing
from cttp_jax.rundir import metrics_writer
from cttp_jax.rundir import workdir_lock
from tests.cttp_jax.training.test_faults import REPO, TINY, _train_cmd

pytestmark = pytest.mark.slow


def test_two_trainings_on_one_workdir(tiny_dataset_dir, tmp_path):
  """The table's two cases: a second `cttp-train` (same config, then another batch
  size) while the first runs fails at once; the first ends normally."""
  workdir = str(tmp_path / "run")
  first = subprocess.Popen(_train_cmd(workdir, tiny_dataset_dir), cwd=REPO,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
  lock = os.path.join(workdir, workdir_lock.LOCK_FILE)
  deadline = time.time() + 120
  while not (os.path.exists(lock) and os.path.getsize(lock)) and time.time() < deadline:
    time.sleep(0.05)
  # The first run is paused (its lock still held) while the second ones try: on a busy
  # machine its 20 steps could otherwise end before a second one starts.
  os.kill(first.pid, signal.SIGSTOP)
  try:
    for config in (TINY, TINY + ":batch_size=32"):
      second = subprocess.run(_train_cmd(workdir, tiny_dataset_dir, config), cwd=REPO,
                              capture_output=True, text=True, timeout=120)
      assert second.returncode == 2, second.stderr[-2000:]
      last = second.stderr.strip().splitlines()[-1]
      assert last.startswith(f"cttp-train: error: {workdir} is in use by another run: "
                             f"PID {first.pid}"), last
  finally:
    os.kill(first.pid, signal.SIGCONT)
  assert first.wait(timeout=300) == 0, first.stderr.read()[-2000:]
  assert sorted(os.listdir(os.path.join(workdir, "checkpoints"))) == ["15", "20"]
  assert [m["step"] for m in metrics_writer.read_metrics(workdir)] == [5, 10, 15, 20]


def test_t3_falls_back_to_the_previous_checkpoint(tiny_dataset_dir, tmp_path):
  """T3 runs share the loop, so the same fallback; the same parameters as uninterrupted."""
  from cttp_jax.configs import loader  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import t3  # pylint: disable=g-import-not-at-top
  config = loader.load_config(loader.config_path("t3") + ":size=tiny,mode=mae",
                              ["train.num_steps=10", "train.checkpoint_every_steps=5",
                               "train.log_every_steps=5"])
  config.data.dir = tiny_dataset_dir
  config.pretraining.num_classes = len(dataset_lib.open_dataset(tiny_dataset_dir).tool_names)
  reference, damaged = str(tmp_path / "reference"), str(tmp_path / "damaged")
  t3.train(config, reference)
  shutil.copytree(reference, damaged)
  os.remove(os.path.join(damaged, "checkpoints", "10", "state", "_METADATA"))
  with pytest.warns(checkpointing.DamagedCheckpointWarning, match="Using step 5"):
    summary = t3.train(config, damaged)
  assert summary["start_step"] == 5
  want, got = (t3.load_backbone(d)[0] for d in (reference, damaged))
  for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(got)):
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("signum,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupt_stops_at_a_step_with_a_checkpoint_and_one_line(tiny_dataset_dir, tmp_path,
                                                                     signum, code):
  """Ctrl-C / kill -TERM: the run stops at a step boundary, saves that step, releases the
  lock and prints one line naming the step and the command that resumes; the rerun says
  where it resumes from and ends as an uninterrupted run would."""
  workdir = str(tmp_path / "run")
  cmd = _train_cmd(workdir, tiny_dataset_dir, TINY + ":num_examples=3200")  # 200 steps.
  proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True)
  metrics = os.path.join(workdir, metrics_writer.METRICS_FILE)
  deadline = time.time() + 300
  while not (os.path.exists(metrics) and os.path.getsize(metrics)) and time.time() < deadline:
    time.sleep(0.05)
  proc.send_signal(signum)
  _, err = proc.communicate(timeout=300)
  assert proc.returncode == code, err[-2000:]
  name = signal.Signals(signum).name
  last = err.strip().splitlines()[-1]
  assert last.startswith(f"cttp-train: stopped by {name} at step ") and \
      last.endswith("Rerun the same command to resume."), last
  assert "Traceback" not in err
  step = int(last.split(" at step ")[1].split()[0])
  assert 0 < step < 200 and str(step) in os.listdir(os.path.join(workdir, "checkpoints"))
  with open(os.path.join(workdir, workdir_lock.LOCK_FILE)) as f:
    assert not f.read()  # The lock was released.
  again = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
  assert again.returncode == 0, again.stderr[-2000:]
  assert f"resuming {workdir} from step {step} of 200" in again.stderr
