"""Sensors as data, the slow tier: training and evaluating with three sensors."""

from __future__ import annotations

import os

import numpy as np
import pytest

from cttp_jax.data import dataset as dataset_lib
from tests.data_prep.test_sensors import THREE

pytestmark = pytest.mark.slow


def test_killed_three_sensor_bridge_run_resumes_identically(tiny3_dataset_dir, tmp_path):
  import sys  # pylint: disable=g-import-not-at-top
  from cttp_jax.configs import tiny3  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import cttp  # pylint: disable=g-import-not-at-top
  from tests import kill_resume  # pylint: disable=g-import-not-at-top
  steps, every = 60, 20
  overrides = [f"--config.train.num_examples={16 * steps}",
               f"--config.train.checkpoint_every_steps={every}",
               "--config.train.log_every_steps=10",
               "--config.loss.pairs=bubble-digit,gelslim-digit"]
  killed = str(tmp_path / "killed")
  cmd = [sys.executable, "-m", "cttp_jax.cli.train",
         f"--config={kill_resume.REPO}/cttp_jax/configs/tiny3.py",
         f"--data-dir={tiny3_dataset_dir}", f"--workdir={killed}"] + overrides
  kill_resume.kill_midway_and_resume(cmd, killed, every, steps)
  config = tiny3.get_config(f"num_examples={16 * steps}")
  config.data.dir = tiny3_dataset_dir
  config.train.checkpoint_every_steps, config.train.log_every_steps = every, 10
  config.loss.pairs = "bubble-digit,gelslim-digit"
  reference = str(tmp_path / "reference")
  cttp.train(config, reference)
  want, got = (kill_resume.final_variables(d, ("params", "batch_stats"))
               for d in (reference, killed))
  assert want.keys() == got.keys()
  assert any("digit" in k for k in want)  # The DIGIT's own running statistics.
  for key in want:
    np.testing.assert_array_equal(got[key], want[key], err_msg=key)


def test_three_sensor_demo_trains_and_evaluates_every_pair(tiny3_dataset_dir, tmp_path):
  """The three-sensor chain at tiny size: train, then the K x K evaluation."""
  from cttp_jax.configs import tiny3  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import cttp  # pylint: disable=g-import-not-at-top
  from experiments import common  # pylint: disable=g-import-not-at-top
  config = tiny3.get_config("num_examples=64")
  config.data.dir = tiny3_dataset_dir
  workdir = str(tmp_path / "run")
  cttp.train(config, workdir)
  results = common.evaluate_run(workdir, dataset_lib.open_dataset(tiny3_dataset_dir), config,
                                evals=("linear_probe", "sensor_pairs"))
  pairs = next(iter(results.values()))["sensor_pairs"]["unseen_grasps"]
  assert pairs["sensors"] == list(THREE)
  accuracy = np.asarray(pairs["classification"]["value"], float)
  assert accuracy.shape == (3, 3) and np.all((accuracy >= 0) & (accuracy <= 1))
  assert os.path.exists(os.path.join(workdir, "eval", "sensor_pairs_unseen_grasps.png"))
