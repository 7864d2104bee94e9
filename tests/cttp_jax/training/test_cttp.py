"""CTTP training: the step, checkpoints, the NaN guard, the loop's rhythm, and config
validation (kill-and-resume, sharding over devices and processes: test_cttp_slow.py)."""

from __future__ import annotations

import json
import os
import signal
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cttp_jax import inference
from cttp_jax.configs import demo
from cttp_jax.configs import paper
from cttp_jax.configs import tiny
from cttp_jax.evaluation.evaluators import base
from cttp_jax.rundir import checkpointing
from cttp_jax.rundir import metrics_writer
from cttp_jax.training import config_checks
from cttp_jax.training import cttp
from cttp_jax.training import loop
from cttp_jax.training import nan_guard
from cttp_jax.training import sharding as sharding_lib
from cttp_jax.training import state as state_lib
from cttp_jax.training import step as step_lib


def _tiny_config(data_dir, **train_overrides):
  config = tiny.get_config()
  config.data.dir = data_dir
  for k, v in train_overrides.items():
    setattr(config.train, k, v)
  return config


@pytest.fixture(scope="module")
def compiled(tiny_dataset_dir):
  config = _tiny_config(tiny_dataset_dir)
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, total_steps=20)
  mesh = sharding_lib.make_mesh()
  return config, model, tx, mesh, step_lib.compile_step(model, tx, config.loss.name, mesh)


def _batch(model, size, n=16, seed=0):
  rng = np.random.default_rng(seed)
  return {s: rng.normal(size=(n, size, size, 3)).astype(np.float32) for s in model.sensors}


def test_step_is_pure_and_learns_on_a_fixed_batch(compiled):
  config, model, tx, mesh, step = compiled
  state = state_lib.init_state(model, tx, config)
  batch = sharding_lib.shard_batch(_batch(model, config.data.image_size), mesh, model.sensors)
  rng = jax.random.key(0)
  a, ma = step_lib.train_step(state, batch, rng, model=model, tx=tx, loss_name="nt_xent")
  b, mb = step_lib.train_step(state, batch, rng, model=model, tx=tx, loss_name="nt_xent")
  assert float(ma["loss"]) == float(mb["loss"])
  assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
  # NT-Xent at initialisation is near log(2N - 1): the model knows nothing yet.
  assert float(ma["loss"]) == pytest.approx(np.log(2 * 16 - 1), abs=0.5)
  losses_seen = []
  s = jax.device_put(state, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))
  for _ in range(15):
    s, m = step(s, batch)
    losses_seen.append(float(m["loss"]))
  assert losses_seen[-1] < losses_seen[0] - 0.05
  assert int(s.step) == 15
  assert step._cache_size() == 1  # pylint: disable=protected-access  # One compile, 15 steps.


def test_nonfinite_batch_leaves_the_state_unchanged(compiled):
  config, model, tx, mesh, _ = compiled
  state = state_lib.init_state(model, tx, config)
  batch = _batch(model, config.data.image_size)
  batch["bubble"][0, 0, 0, 0] = np.nan
  new_state, metrics = step_lib.train_step(state, batch, jax.random.key(0), model=model, tx=tx,
                                        loss_name="nt_xent")
  assert bool(metrics["nonfinite"])
  for x, y in zip(jax.tree.leaves(state), jax.tree.leaves(new_state)):
    np.testing.assert_array_equal(x, y)


def test_nan_stops_training_and_keeps_the_last_good_checkpoint(tiny_dataset_dir, tmp_path,
                                                               monkeypatch):
  config = _tiny_config(tiny_dataset_dir, checkpoint_every_steps=5, log_every_steps=1)
  real_shard = sharding_lib.shard_batch
  calls = {"n": 0}

  def poisoned(batch, mesh, keys):
    calls["n"] += 1
    if calls["n"] == 8:  # Step 8: after the checkpoint at step 5.
      batch = dict(batch, bubble=np.full_like(batch["bubble"], np.nan))
    return real_shard(batch, mesh, keys)

  monkeypatch.setattr(sharding_lib, "shard_batch", poisoned)
  with pytest.raises(nan_guard.TrainingDiverged, match=r"NaN/inf.*last good checkpoint \(step 5\)"):
    cttp.train(config, str(tmp_path))
  encoder = inference.load_run(str(tmp_path))
  assert encoder.step == 5
  assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(encoder.variables))


def _rhythm(first, num_steps, stop_after=None, signal_at=None, log_every=3, ckpt_every=4,
            calls=None):
  """The calls loop.step_rhythm makes, for a step that does nothing."""
  config = tiny.get_config()
  config.train.log_every_steps, config.train.checkpoint_every_steps = log_every, ckpt_every
  calls = [] if calls is None else calls

  def step(i):
    if stop_after is not None and i >= stop_after:
      return None
    if i == signal_at:
      signal.raise_signal(signal.SIGTERM)
    calls.append(("step", i))
    return {"loss": jnp.zeros(())}

  def log(done, window):
    calls.append(("log", done, window.steps))
    return {"loss": 0.0}

  loop.step_rhythm(config, first=first, num_steps=num_steps, step=step, log=log,
                   save=lambda done: calls.append(("save", done)), workdir="/tmp/run")
  return calls


def test_the_rhythm_logs_and_saves_on_its_beat_and_at_the_end():
  calls = _rhythm(first=1, num_steps=9)
  assert [c for c in calls if c[0] != "step"] == [
      ("log", 3, 1), ("save", 4), ("log", 6, 3), ("save", 8), ("log", 9, 3), ("save", 9)]
  assert [c[1] for c in calls if c[0] == "step"] == list(range(1, 9))
  # The first step's window is its compile only: the throughput counts from the next.
  assert _rhythm(first=0, num_steps=2, log_every=1)[1] == ("log", 1, 0)
  assert _rhythm(first=5, num_steps=5) == []  # A finished run steps nothing.


def test_the_rhythm_ends_when_nothing_is_left_to_train():
  assert _rhythm(first=0, num_steps=9, stop_after=2) == [("step", 0), ("step", 1)]


def test_a_signal_ends_the_rhythm_at_the_step_boundary_logged_and_saved():
  if threading.current_thread() is not threading.main_thread():
    pytest.skip("signal handlers are the main thread's")  # Else SIGTERM would end the test run.
  calls = []
  with pytest.raises(loop.TrainingInterrupted, match="stopped by SIGTERM at step 2 of 9") as e:
    _rhythm(first=0, num_steps=9, signal_at=1, calls=calls)
  assert e.value.exit_code == 128 + signal.SIGTERM
  assert calls == [("step", 0), ("step", 1), ("log", 2, 1), ("save", 2)]


def test_checkpoint_holds_state_data_and_config(tiny_dataset_dir, tmp_path):
  config = _tiny_config(tiny_dataset_dir, keep_checkpoints=2, checkpoint_every_steps=5)
  summary = cttp.train(config, str(tmp_path))
  steps = sorted(int(d) for d in os.listdir(checkpointing.checkpoint_dir(str(tmp_path)))
                 if d.isdigit())
  assert steps == [15, 20]  # Every 5 steps, the last 2 kept.
  items = set(os.listdir(os.path.join(checkpointing.checkpoint_dir(str(tmp_path)), "20")))
  assert {"state", "data", "config"} <= items
  metrics = metrics_writer.read_metrics(str(tmp_path))
  assert [m["step"] for m in metrics] == [5, 10, 15, 20]
  for key in ("loss", "temperature", "grad_norm", "positive_cosine", "negative_cosine",
              "pairs_per_s"):
    assert key in metrics[-1]
  assert os.listdir(os.path.join(str(tmp_path), "tensorboard"))
  with open(os.path.join(str(tmp_path), "config.json")) as f:
    assert json.load(f)["train"]["global_batch_size"] == 16
  # Rerunning a finished run restores it and trains nothing more.
  again = cttp.train(config, str(tmp_path))
  assert again["start_step"] == again["steps"] == summary["steps"]
  other = _tiny_config(tiny_dataset_dir, keep_checkpoints=2, checkpoint_every_steps=5)
  other.loss.temperature = 0.1
  with pytest.raises(checkpointing.ConfigMismatch, match="loss.temperature: 0.5 -> 0.1"):
    cttp.train(other, str(tmp_path))
  embeddings = inference.load_run(str(tmp_path)).embed(
      np.zeros((3, 16, 16, 3), np.float32), "gelslim", batch_size=2)
  assert embeddings[0].shape == (3, 8) and embeddings[1].shape == (3, 8)  # h: 2 stages of width 4, 8.


def test_config_validation(tiny_dataset_dir):
  config = _tiny_config(tiny_dataset_dir)
  config.train.num_epochs = 3  # Both set.
  with pytest.raises(ValueError, match="exactly one of config.train.num_epochs"):
    config_checks.total_steps(config, 100)
  config = _tiny_config(tiny_dataset_dir, num_examples=8)
  with pytest.raises(ValueError, match="0 steps"):
    config_checks.total_steps(config, 100)
  config = _tiny_config(tiny_dataset_dir)
  config.optim.schedule = "linear"
  with pytest.raises(ValueError, match="schedule must be 'constant' or 'cosine'"):
    state_lib.make_optimizer(config, 10)
  config = _tiny_config(tiny_dataset_dir)
  config.optim.learning_rate = -1.0
  with pytest.raises(ValueError, match="learning_rate must be positive"):
    state_lib.make_optimizer(config, 10)
  config = _tiny_config("")
  with pytest.raises(ValueError, match="--data-dir"):
    cttp.train(config, "/tmp/unused")
  sharding_lib.check_batch_divides(3, sharding_lib.make_mesh(jax.devices()[:1]))  # 1 device divides all.


def test_optimizer_options_follow_optax():
  config = tiny.get_config()
  config.optim.schedule, config.optim.warmup_steps = "cosine", 4
  config.optim.weight_decay = 0.1
  tx = state_lib.make_optimizer(config, total_steps=20)
  params = {"w": jnp.ones(3)}
  grads = {"w": jnp.full(3, 0.5)}
  ours = tx.update(grads, tx.init(params), params)[0]
  ref_tx = __import__("optax").adamw(
      __import__("optax").warmup_cosine_decay_schedule(0.0, 3e-4, 4, 20), weight_decay=0.1)
  ref = ref_tx.update(grads, ref_tx.init(params), params)[0]
  np.testing.assert_allclose(ours["w"], ref["w"])


def test_paper_config_is_the_authors_setting():
  c = paper.get_config()
  assert c.model.encoder["name"] == "resnet50" and c.model.encoder["width"] == 64
  assert (c.train.global_batch_size, c.train.num_epochs, c.seed) == (128, 100, 42)
  assert (c.loss.name, c.loss.temperature) == ("nt_xent", 0.5)
  assert c.optim.learning_rate == 3e-4 and c.optim.weight_decay == 0.0
  assert c.data.image_size == 224 and not c.data.augment
  assert c.model.share_encoder and c.model.bn_mode == "per_sensor"
  assert (c.model.head_hidden_dim, c.model.head_out_dim) == (2048, 64)
  assert demo.get_config().data.image_size < 224


def test_periodic_evals_are_logged_as_learning_curves(tiny_dataset_dir, tmp_path):
  """config.train_evals runs evaluators during training; their figures land in metrics.jsonl."""
  config = _tiny_config(tiny_dataset_dir, num_examples=160, log_every_steps=5,
                        checkpoint_every_steps=10)
  config.train_evals.names = ("knn", "retrieval")
  config.train_evals.max_examples = 48
  cttp.train(config, str(tmp_path))
  logged = [m for m in metrics_writer.read_metrics(str(tmp_path)) if "eval/retrieval/z_R@1" in m]
  assert [m["step"] for m in logged] == [5, 10]
  assert all(0 <= m["eval/unseen_grasps/knn_within"] <= 100 for m in logged)
  assert os.path.getsize(os.path.join(str(tmp_path), "learning_curves.png")) > 0
  config.train_evals.names = ("bogus",)
  with pytest.raises(ValueError, match="unknown evaluator 'bogus'"):
    cttp.train(config, str(tmp_path / "other"))


def test_curves_at_evenly_spaced_points_and_timed(tiny_dataset_dir, tmp_path):
  """train_evals.num_points: evaluations only at the log steps crossing each of
  num_points marks (and the last step); every log records train_s, evals eval_s."""
  config = _tiny_config(tiny_dataset_dir, num_examples=320, log_every_steps=2,
                        checkpoint_every_steps=20)
  config.train_evals.names = ("knn",)
  config.train_evals.max_examples = 32
  config.train_evals.num_points = 3
  cttp.train(config, str(tmp_path))
  metrics = metrics_writer.read_metrics(str(tmp_path))
  # 20 steps, marks at 20/3, 40/3, 20: the first log steps at or past them.
  assert [m["step"] for m in metrics if "eval/unseen_grasps/knn_within" in m] == [8, 14, 20]
  assert all(m["train_s"] > 0 for m in metrics)
  assert all(("eval_s" in m) == ("eval/unseen_grasps/knn_within" in m) for m in metrics)


def test_train_evals_read_validation_grasps(tiny_dataset_dir):
  """split_map feeds the unseen-grasps evaluators validation rows under the test name."""
  from cttp_jax.data import dataset as dataset_lib
  from cttp_jax.data import pipeline
  from cttp_jax.evaluation import registry
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  seen = []

  class Recorder:
    image_size = 16

    def identity(self):
      return {"name": "recorder"}

    def embed(self, images, sensor, batch_size):
      del batch_size
      if sensor == "bubble":
        seen.append(images)
      flat = images.reshape(len(images), -1)[:, :8]
      return flat, flat

  config = _tiny_config(tiny_dataset_dir)
  evals = registry.select(config.evals, ("retrieval",))  # Reads unseen_grasps_test only.
  split_map = dict(config.train_evals.split_map)
  assert split_map == base.VALIDATION_SPLITS  # No test split is read during training.
  registry.run_evals(Recorder(), ds, evals, batch_size=32, split_map=split_map)
  val = pipeline.preprocessed_split(ds, "unseen_grasps_val", 16)
  test = pipeline.preprocessed_split(ds, "unseen_grasps_test", 16)
  assert len(seen) == 1 and len(seen[0]) == len(val)
  np.testing.assert_array_equal(seen[0], np.stack([val[i]["bubble"] for i in range(len(val))]))
  assert not np.array_equal(seen[0][0], test[0]["bubble"])
  with pytest.raises(ValueError, match="never cached"):
    registry.run_evals(Recorder(), ds, evals, cache_dir="/tmp/x", max_examples=8)


def test_validation_view_splits_unseen_tools_val_by_grasp(tiny_dataset_dir, tmp_path):
  """Under base.VALIDATION_SPLITS the unseen-tools heads train on one half of
  unseen_tools_val's grasps and are tested on the other: the halves partition its
  rows, share no grasp, keep both fingers of a grasp together, and no test split is
  embedded (cached or not)."""
  from cttp_jax.data import dataset as dataset_lib
  from cttp_jax.evaluation import features as features_lib
  from cttp_jax.evaluation import registry
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  got = {}

  def record(features, config, context):
    del config, context
    got.update(features)
    return {"classification": {}}

  class Pixels:
    image_size = 16

    def identity(self):
      return {"name": "pixels"}

    def embed(self, images, sensor, batch_size):
      del sensor, batch_size
      flat = images.reshape(len(images), -1)[:, :8]
      return flat, flat

  config = _tiny_config(tiny_dataset_dir)
  evals = registry.select(config.evals, ("linear_probe",))
  embedded = []
  real_compute = features_lib.compute_features
  with pytest.MonkeyPatch.context() as mp:
    mp.setattr(registry.linear_probe, "evaluate", record)
    mp.setattr(features_lib, "compute_features",
               lambda enc, ds_, split, *a, **k: embedded.append(split) or real_compute(enc, ds_, split, *a, **k))
    registry.run_evals(Pixels(), ds, evals, batch_size=32, cache_dir=str(tmp_path / "cache"),
                       split_map=base.VALIDATION_SPLITS)
  assert sorted(set(embedded)) == ["train", "unseen_grasps_val", "unseen_tools_val"]
  a, b = got["unseen_tools_val"]["bubble"], got["unseen_tools_test"]["bubble"]
  grasps = lambda f: {(int(t), int(g)) for t, g in zip(f["tool"], f["grasp_id"])}
  assert not grasps(a) & grasps(b)
  assert len(a["tool"]) + len(b["tool"]) == ds.num_examples("unseen_tools_val")
  assert abs(len(grasps(a)) - len(grasps(b))) <= 1
  for half in (a, b):  # Both fingers of each grasp.
    _, counts = np.unique(np.stack([half["tool"], half["grasp_id"]], 1), axis=0, return_counts=True)
    assert set(counts.tolist()) == {2}
  with pytest.raises(ValueError, match="a half is one of a, b"):
    features_lib.parse_source("unseen_tools_val:c")


def test_supervised_step_is_cross_entropy_of_the_named_sensor(tiny_dataset_dir):
  """loss tool_cross_entropy: the step's loss is numpy's cross-entropy of the head's
  outputs on the named sensor's labels; the other sensor only updates its BN statistics."""
  from cttp_jax import losses
  from cttp_jax.configs import supervised
  from cttp_jax.models import cttp as cttp_lib
  config = supervised.get_config("base=tiny,sensors=gelslim")
  config.data.dir = tiny_dataset_dir
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, total_steps=1)
  state = state_lib.init_state(model, tx, config)
  batch = _batch(model, config.data.image_size)
  labels = np.arange(16) % 12
  _, metrics = step_lib.train_step(state, {**batch, "tool": jnp.asarray(labels)}, jax.random.key(0),
                                model=model, tx=tx, loss_name=losses.SUPERVISED,
                                supervised_sensors=("gelslim",))
  out, _ = cttp_lib.apply_model(model, state.params, state.batch_stats, batch, train=True)
  logits = np.asarray(out["z"]["gelslim"], np.float64)
  log_z = np.log(np.exp(logits - logits.max(1, keepdims=True)).sum(1)) + logits.max(1)
  expected = np.mean(log_z - logits[np.arange(16), labels])
  np.testing.assert_allclose(float(metrics["loss"]), expected, rtol=1e-5)


def test_supervised_run_trains_and_checks_its_head(tiny_dataset_dir, tmp_path):
  from cttp_jax.configs import supervised
  config = supervised.get_config("base=tiny")
  config.data.dir = tiny_dataset_dir
  summary = cttp.train(config, str(tmp_path / "run"))
  assert summary["steps"] == 20 and np.isfinite(summary["final_loss"])
  losses_logged = [m["loss"] for m in metrics_writer.read_metrics(str(tmp_path / "run"))]
  assert losses_logged[-1] < losses_logged[0]  # Cross-entropy on labels falls in 20 steps.
  config.model.head_out_dim = 8
  with pytest.raises(ValueError, match="one logit per tool"):
    cttp.train(config, str(tmp_path / "small_head"))
  config.model.head_out_dim = 12
  config.loss.sensors = ("digit",)
  with pytest.raises(ValueError, match="config.loss.sensors"):
    cttp.train(config, str(tmp_path / "bad_sensor"))
