"""CTTP training, the slow tier: kill-and-resume, and sharding over devices and processes."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from cttp_jax.rundir import metrics_writer
from cttp_jax.training import cttp
from tests import kill_resume
from tests import paths
from tests.cttp_jax.training.test_cttp import _tiny_config

pytestmark = pytest.mark.slow
SCRIPTS = paths.SCRIPTS
REPO = paths.REPO


def test_killed_run_resumes_identically(tiny_dataset_dir, tmp_path):
  steps, every = 120, 20
  overrides = [f"--config.train.num_examples={16 * steps}",
               f"--config.train.checkpoint_every_steps={every}",
               "--config.train.log_every_steps=10"]
  killed = str(tmp_path / "killed")
  cmd = [sys.executable, "-m", "cttp_jax.cli.train", f"--config={REPO}/cttp_jax/configs/tiny.py",
         f"--data-dir={tiny_dataset_dir}", f"--workdir={killed}"] + overrides
  kill_resume.kill_midway_and_resume(cmd, killed, 2 * every, steps)

  reference = str(tmp_path / "reference")
  config = _tiny_config(tiny_dataset_dir, num_examples=16 * steps,
                        checkpoint_every_steps=every, log_every_steps=10)
  cttp.train(config, reference)
  want, got = (kill_resume.final_variables(d) for d in (reference, killed))
  assert want.keys() == got.keys()
  for key in want:
    np.testing.assert_array_equal(got[key], want[key], err_msg=key)
  logged = [m["step"] for m in metrics_writer.read_metrics(killed)]
  assert logged == list(range(10, steps + 1, 10))  # No duplicates from the killed part.


def test_eight_devices_match_one_device():
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=8",
             JAX_PLATFORMS="cpu")
  result = subprocess.run([sys.executable, os.path.join(SCRIPTS, "multidevice_check.py")],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
  assert result.returncode == 0, result.stderr[-3000:]
  out = json.loads(result.stdout.strip().splitlines()[-1])
  assert out["loss_8"] == pytest.approx(out["loss_1"], rel=1e-5)
  assert out["grad_max_diff"] < 1e-5 * max(1.0, out["grad_max_abs"])
  assert out["param_max_diff"] < 1e-5
  assert out["batch_stats_max_diff"] < 1e-5
  assert out["seeds_max_diff"] < 1e-5  # Seeds trained together (cttp_jax/training/seeds.py).
  assert out["seed_vs_lone_max_diff"] < 1e-5
  assert out["three_sensors"] == ["bubble", "gelslim", "digit"]
  assert out["three_loss_8"] == pytest.approx(out["three_loss_1"], rel=1e-5)
  assert out["three_max_diff"] < 1e-5
  assert out["kernel_keys"] == ["bubble", "gelslim", "pose", "finger"]
  assert out["kernel_loss_8"] == pytest.approx(out["kernel_loss_1"], rel=1e-5)
  assert out["kernel_max_diff"] < 1e-5
  assert "not divisible by the 8 devices" in out["refused"]


def _free_port():
  with socket.socket() as s:
    s.bind(("localhost", 0))
    return s.getsockname()[1]


def test_two_processes_match_one_process(tiny_dataset_dir, tmp_path):
  worker = os.path.join(SCRIPTS, "multiprocess_worker.py")
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  env.pop("XLA_FLAGS", None)
  port = _free_port()
  multi = str(tmp_path / "multi")
  procs = [subprocess.Popen([sys.executable, worker, str(i), "2", str(port), tiny_dataset_dir,
                             multi], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True) for i in range(2)]
  outputs = [p.communicate(timeout=600) for p in procs]
  for p, (_, err) in zip(procs, outputs):
    assert p.returncode == 0, err[-3000:]
  single = str(tmp_path / "single")
  subprocess.run([sys.executable, worker, "0", "1", "0", tiny_dataset_dir, single], cwd=REPO,
                 env=env, check=True, capture_output=True, timeout=600)
  a = np.load(os.path.join(multi, "final_params.npz"))
  b = np.load(os.path.join(single, "final_params.npz"))
  assert float(a["loss"]) == pytest.approx(float(b["loss"]), rel=1e-5)
  assert set(a.files) == set(b.files)
  for key in a.files:
    np.testing.assert_allclose(a[key], b[key], rtol=1e-5, atol=1e-6, err_msg=key)


def test_a_run_pretrains_on_the_union_of_train_and_the_extra_tools(tiny_tools_dataset_dir, tmp_path):
  """data.train_split "train+extra_tools_train": the run counts and reads both splits."""
  from cttp_jax.data import dataset as dataset_lib
  config = _tiny_config(tiny_tools_dataset_dir, num_examples=32)
  config.data.train_split = "train+extra_tools_train"
  cttp.train(config, str(tmp_path / "run"))
  ds = dataset_lib.open_dataset(tiny_tools_dataset_dir)
  assert ds.num_examples(config.data.train_split) == (ds.num_examples("train")
                                                      + ds.num_examples("extra_tools_train"))
  assert metrics_writer.read_metrics(str(tmp_path / "run"))[-1]["step"] == 32 // config.train.global_batch_size
