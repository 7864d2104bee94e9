"""Seeds trained together (cttp_jax/training/seeds.py) against the same seeds trained
alone by cttp.train: parameters and BatchNorm statistics, the run directory's
layout and evaluation, the per-seed NaN guard, and resumption."""

from __future__ import annotations

import os
import shutil
import sys

import jax
import numpy as np
import pytest

from cttp_jax.configs import tiny
from cttp_jax.rundir import checkpointing
from cttp_jax.rundir import config_io
from cttp_jax.rundir import metrics_writer
from cttp_jax.training import cttp
from cttp_jax.training import nan_guard
from cttp_jax.training import seeds as seeds_lib
from cttp_jax.training import state as state_lib
from experiments import common
from tests import kill_resume
from tests import paths

# Every test here trains seeds together (an option, off by default): the slow tier.
pytestmark = pytest.mark.slow

SEEDS = (42, 43)
STEPS = 10
REPO = paths.REPO
# vmap batches the convolutions differently from the lone step: equal up to
# float32 rounding, grown through a few Adam steps.
RTOL, ATOL = 1e-4, 2e-5


def _config(data_dir, seed, steps=STEPS):
  config = tiny.get_config(f"seed={seed}")
  config.data.dir = data_dir
  config.train.num_examples = 16 * steps
  config.train.checkpoint_every_steps = 5
  config.train.log_every_steps = 5
  return config


def _variables(workdir, step=None):
  """{'params/...' or 'batch_stats/...': array} of a run's checkpoint, read back
  through the path evaluation uses (checkpointing.restore_state)."""
  config = config_io.read_config(workdir)
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, total_steps=1)
  abstract = jax.eval_shape(lambda: state_lib.init_state(model, tx, config))
  state, _, got_step = checkpointing.restore_state(workdir, abstract, step)
  flat = jax.tree_util.tree_flatten_with_path({"params": state.params,
                                               "batch_stats": state.batch_stats})[0]
  return got_step, {jax.tree_util.keystr(k): np.asarray(v) for k, v in flat}


def _assert_close(got_dir, want_dir, step=None):
  got_step, got = _variables(got_dir, step)
  want_step, want = _variables(want_dir, step)
  assert got_step == want_step
  assert got.keys() == want.keys() and any("batch_stats" in k for k in got)
  for key in want:
    np.testing.assert_allclose(got[key], want[key], rtol=RTOL, atol=ATOL, err_msg=key)


def _layout(workdir):
  """Every path under a run, the names that differ from run to run blanked: the
  TensorBoard event file's (host and time) and orbax's data files' (random)."""
  paths = set()
  for root, _, files in os.walk(workdir):
    rel = os.path.relpath(root, workdir)
    for name in files:
      random_name = rel == "tensorboard" or os.path.basename(rel) == "d"
      paths.add(os.path.join(rel, "NAME" if random_name else name))
  return paths


@pytest.fixture(scope="module")
def alone(tiny_dataset_dir, tmp_path_factory):
  """Each seed trained by itself: the reference."""
  root = tmp_path_factory.mktemp("alone")
  dirs = {}
  for seed in SEEDS:
    dirs[seed] = str(root / f"seed{seed}")
    cttp.train(_config(tiny_dataset_dir, seed), dirs[seed])
  return dirs


@pytest.fixture(scope="module")
def together(tiny_dataset_dir, tmp_path_factory):
  root = tmp_path_factory.mktemp("together")
  dirs = {seed: str(root / f"seed{seed}") for seed in SEEDS}
  summaries = seeds_lib.train_seeds([_config(tiny_dataset_dir, s) for s in SEEDS],
                                      [dirs[s] for s in SEEDS])
  assert [s["steps"] for s in summaries] == [STEPS] * len(SEEDS)
  return dirs


def test_each_seed_equals_that_seed_trained_alone(alone, together):
  for seed in SEEDS:
    _assert_close(together[seed], alone[seed])
    _assert_close(together[seed], alone[seed], step=5)
  # Different seeds did train differently (the comparison can fail).
  _, a = _variables(together[42])
  _, b = _variables(together[43])
  assert any(not np.allclose(a[k], b[k], rtol=RTOL, atol=ATOL) for k in a)


def test_run_directory_is_a_lone_runs_and_evaluates(alone, together, tiny_dataset_dir):
  for seed in SEEDS:
    assert _layout(together[seed]) == _layout(alone[seed])
    got, want = (metrics_writer.read_metrics(d[seed]) for d in (together, alone))
    assert [m["step"] for m in got] == [m["step"] for m in want] == [5, 10]
    assert set(got[-1]) == set(want[-1])
    np.testing.assert_allclose(got[-1]["loss"], want[-1]["loss"], rtol=1e-4)
    assert (config_io.config_to_dict(config_io.read_config(together[seed]))
            == config_io.config_to_dict(config_io.read_config(alone[seed])))
  config = _config(tiny_dataset_dir, 43)
  variants = common.evaluate_run(together[43], common.dataset_lib.open_dataset(tiny_dataset_dir),
                                 config, evals=["knn"])
  assert next(iter(variants.values()))["encoder"]["step"] == STEPS


def test_a_seed_behind_the_others_catches_up_alone(alone, together, tmp_path, tiny_dataset_dir):
  """Seed 43 resumes from step 5 while 42 is finished: it steps alone
  (the others masked) and ends as its lone run."""
  dirs = {s: str(tmp_path / f"seed{s}") for s in SEEDS}
  for seed in SEEDS:
    shutil.copytree(together[seed], dirs[seed])
  shutil.rmtree(os.path.join(checkpointing.checkpoint_dir(dirs[43]), str(STEPS)))
  summaries = seeds_lib.train_seeds([_config(tiny_dataset_dir, s) for s in SEEDS],
                                      [dirs[s] for s in SEEDS])
  assert [s["start_step"] for s in summaries] == [STEPS, 5]
  for seed in SEEDS:
    _assert_close(dirs[seed], alone[seed])
  assert [m["step"] for m in metrics_writer.read_metrics(dirs[43])] == [5, 10]


def test_nan_in_one_seed_stops_that_seed_only(alone, tmp_path, tiny_dataset_dir, monkeypatch):
  real = seeds_lib.shard_seed_batches
  calls = {"n": 0}

  def poisoned(batches, mesh, keys):
    calls["n"] += 1
    if calls["n"] == 8:  # Step 8 of seed 43 only: after its checkpoint at step 5.
      batches = list(batches)
      batches[1] = dict(batches[1], bubble=np.full_like(batches[1]["bubble"], np.nan))
    return real(batches, mesh, keys)

  monkeypatch.setattr(seeds_lib, "shard_seed_batches", poisoned)
  dirs = {s: str(tmp_path / f"seed{s}") for s in SEEDS}
  with pytest.raises(nan_guard.TrainingDiverged, match=r"seed43: loss or gradients became NaN/inf.*"
                     r"last good checkpoint \(step 5\)") as raised:
    seeds_lib.train_seeds([_config(tiny_dataset_dir, s) for s in SEEDS],
                            [dirs[s] for s in SEEDS])
  assert "seed42" not in str(raised.value)
  _assert_close(dirs[42], alone[42])
  step, variables = _variables(dirs[43])
  assert step == 5 and all(np.all(np.isfinite(v)) for v in variables.values())


def test_configs_must_differ_in_seed_only(tiny_dataset_dir, tmp_path):
  a, b = _config(tiny_dataset_dir, 42), _config(tiny_dataset_dir, 43)
  b.loss.temperature = 0.1
  with pytest.raises(ValueError, match="beyond the seed: loss.temperature: 0.5 -> 0.1"):
    seeds_lib.train_seeds([a, b], [str(tmp_path / "a"), str(tmp_path / "b")])
  with pytest.raises(ValueError, match="seeds must differ"):
    seeds_lib.train_seeds([a, a], [str(tmp_path / "a"), str(tmp_path / "b")])
  with pytest.raises(ValueError, match="workdirs must differ"):
    seeds_lib.train_seeds([a, _config(tiny_dataset_dir, 43)], [str(tmp_path / "a")] * 2)


def test_killed_seeds_run_resumes(alone, tiny_dataset_dir, tmp_path):
  steps = 60
  root = str(tmp_path / "killed")
  cmd = [sys.executable, os.path.join(paths.SCRIPTS, "train_seeds_worker.py"),
         tiny_dataset_dir, root, str(steps), ",".join(map(str, SEEDS))]
  kill_resume.kill_midway_and_resume(cmd, os.path.join(root, "seed42"), 20, steps)
  for seed in SEEDS:
    reference = str(tmp_path / f"alone{seed}")
    config = _config(tiny_dataset_dir, seed, steps)
    config.train.checkpoint_every_steps = 10
    cttp.train(config, reference)
    _assert_close(os.path.join(root, f"seed{seed}"), reference)
    logged = [m["step"] for m in metrics_writer.read_metrics(os.path.join(root, f"seed{seed}"))]
    assert logged == list(range(5, steps + 1, 5))  # No duplicates from the killed part.
