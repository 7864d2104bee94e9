"""The T3 trainer on the shared loop, the slow tier: a run's checkpoints, metrics, pose
statistics, eval hook and backbone, and kill-and-resume."""

from __future__ import annotations

import os
import sys

import jax
import numpy as np
import pytest

from cttp_jax.rundir import checkpointing
from cttp_jax.rundir import metrics_writer
from data_prep import pose as pose_lib
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.models import t3_pretrainer
from cttp_jax.training import state as state_lib
from cttp_jax.training import t3
from tests import kill_resume
from tests import paths
from tests.cttp_jax.training.test_t3 import CONFIG_ARG, _config

pytestmark = pytest.mark.slow
REPO = paths.REPO


def test_run_checkpoints_pose_statistics_and_backbone(tiny_dataset_dir, tmp_path):
  workdir = str(tmp_path / "pose")
  config = _config(tiny_dataset_dir, "pose", num_steps=4, checkpoint_every_steps=2,
                   log_every_steps=2)
  hook_calls = []

  def eval_hook(step, state):
    hook_calls.append(int(state.step))
    return {"probe_score": 0.5 * step}

  summary = t3.train(config, workdir, eval_hook=eval_hook)
  assert (summary["steps"], summary["start_step"]) == (4, 0)
  assert hook_calls == [2, 4]
  steps = sorted(int(d) for d in os.listdir(checkpointing.checkpoint_dir(workdir)) if d.isdigit())
  assert steps == [2, 4]
  logged = metrics_writer.read_metrics(workdir)
  assert [m["step"] for m in logged] == [2, 4]
  assert [m["probe_score"] for m in logged] == [1.0, 2.0]
  for key in ("loss", "loss_bubble", "loss_gelslim", "grad_norm", "pairs_per_s"):
    assert key in logged[-1]
  # Pose statistics of the train split, read here from the raw records.
  source = dataset_lib.open_dataset(tiny_dataset_dir).source("train")
  poses = np.array([[source[i]["pose"][k] for k in pose_lib.POSE_FIELDS]
                    for i in range(len(source))])
  state = summary["state"]
  np.testing.assert_allclose(state.pose_mean, poses.mean(0), rtol=1e-5)
  np.testing.assert_allclose(state.pose_std, poses.std(0), rtol=1e-5)
  backbone, saved, step = t3.load_backbone(workdir)
  assert step == 4 and saved.pretraining.mode == "pose"
  for a, b in zip(jax.tree.leaves(backbone), jax.tree.leaves(state.params["backbone"])):
    np.testing.assert_array_equal(a, b)
  # A finished run trains nothing more; another config is refused.
  again = t3.train(config, workdir)
  assert again["start_step"] == again["steps"] == 4
  other = _config(tiny_dataset_dir, "pose", num_steps=4, checkpoint_every_steps=2,
                  log_every_steps=2)
  other.optim.learning_rate = 1e-3
  with pytest.raises(checkpointing.ConfigMismatch, match="optim.learning_rate"):
    t3.train(other, workdir)


def _final_state(workdir, config):
  pretrainer = t3_pretrainer.make_pretrainer(config)
  tx = state_lib.make_optimizer(config, config.train.num_steps)
  abstract = jax.eval_shape(t3.state_initializer(pretrainer, tx, config,
                                                       (np.zeros(3), np.ones(3))))
  state, _, step = checkpointing.restore_state(workdir, abstract)
  assert step == config.train.num_steps
  return {jax.tree_util.keystr(k): np.asarray(v)
          for k, v in jax.tree_util.tree_flatten_with_path(state)[0]}


def _logged(workdir):
  timing = ("compile_s", "pairs_per_s", "train_s", "eval_s")
  return [{k: v for k, v in m.items() if k not in timing}
          for m in metrics_writer.read_metrics(workdir)]


@pytest.mark.parametrize("mode", ["mae", "pose"])  # MAE draws masks; pose has statistics.
def test_killed_t3_run_resumes_identically(tiny_dataset_dir, tmp_path, mode):
  steps, every = 160, 20
  killed = str(tmp_path / "killed")
  cmd = [sys.executable, "-m", "cttp_jax.cli.t3_train",
         f"--config={REPO}/cttp_jax/configs/t3.py:{CONFIG_ARG},mode={mode}",
         f"--data-dir={tiny_dataset_dir}", f"--workdir={killed}",
         f"--config.train.num_steps={steps}", f"--config.train.checkpoint_every_steps={every}",
         "--config.train.log_every_steps=10"]
  kill_resume.kill_midway_and_resume(cmd, killed, 2 * every, steps)

  reference = str(tmp_path / "reference")
  config = _config(tiny_dataset_dir, mode, num_steps=steps, checkpoint_every_steps=every,
                   log_every_steps=10)
  t3.train(config, reference)
  want, got = _final_state(reference, config), _final_state(killed, config)
  assert want.keys() == got.keys()
  for key in want:
    np.testing.assert_array_equal(got[key], want[key], err_msg=key)
  want_logged, got_logged = _logged(reference), _logged(killed)
  assert [m["step"] for m in got_logged] == list(range(10, steps + 1, 10))  # No duplicates.
  assert got_logged == want_logged
