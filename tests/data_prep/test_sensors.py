"""Sensors as data: the registry, three-sensor datasets, their preprocessing and the
pair-restricted losses, against independent numpy references."""

from __future__ import annotations

import itertools
import json
import os
import shutil

import jax
import numpy as np
import pytest

from cttp_jax import losses
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import pipeline
from cttp_jax.data import preprocess
from data_prep import sensors as sensors_lib

THREE = ("bubble", "gelslim", "digit")


# ---- The registry ----

def test_metadata_round_trip_and_legacy_default():
  entries = sensors_lib.metadata_entries({"bubble": (70, 88), "digit": (120, 90)})
  assert [e["name"] for e in entries] == ["bubble", "digit"]
  found = sensors_lib.from_metadata(entries, "ds")
  assert [(s.name, s.shape, s.spec.kind) for s in found] == [
      ("bubble", (70, 88), "depth"), ("digit", (120, 90), "rgb_difference")]
  legacy = sensors_lib.from_metadata(None, "ds", {"bubble": (1, 2), "gelslim": (3, 4)})
  assert [(s.name, s.shape) for s in legacy] == [("bubble", (1, 2)), ("gelslim", (3, 4))]


@pytest.mark.parametrize("entries, message", [
    ([{"name": "tacto", "shape": [2, 2]}], "unknown sensor 'tacto'"),
    ([{"name": "digit", "shape": [2, 2], "kind": "depth"}], "has kind 'depth'"),
    ([{"name": "digit", "shape": [2, 2], "rotate_k": 3}], "has rotate_k 3"),
    ([{"name": "digit", "shape": [2]}], "expected (height, width)"),
    ([{"name": "digit", "shape": [2, 2]}, {"name": "digit", "shape": [2, 2]}], "twice"),
    ([], "non-empty list"),
])
def test_bad_sensor_lists_are_named(entries, message):
  with pytest.raises(sensors_lib.SensorError, match="mydata") as e:
    sensors_lib.from_metadata(entries, "mydata")
  assert message in str(e.value)


# ---- Three-sensor datasets ----

def test_three_sensor_dataset_lists_its_sensors_and_stats(tiny3_dataset_dir):
  ds = dataset_lib.open_dataset(tiny3_dataset_dir)
  assert ds.sensor_names == THREE
  assert ds.sensor("digit").shape == (48, 36)
  with open(os.path.join(ds.directory, "cttp_stats.json")) as f:
    stats = json.load(f)
  # Independent: every train example (tiny3 has fewer than the 2,000 the stats sample).
  source = ds.source("train")
  diffs = np.concatenate([(source[i]["digit"].astype(np.float64) - source[i]["digit_ref"])
                          .reshape(-1, 3) / 255 for i in range(len(source))])
  np.testing.assert_allclose(stats["digit_mean"], diffs.mean(0), rtol=1e-6, atol=1e-9)
  np.testing.assert_allclose(stats["digit_std"], diffs.std(0), rtol=1e-6)


def test_every_sensor_of_a_grasp_is_in_one_example(tiny3_dataset_dir, tiny_dataset_dir):
  """The splits are per grasp, shared by all sensors: the three-sensor build holds the
  two-sensor build's examples (same keys, same images) plus the DIGIT."""
  three, two = (dataset_lib.open_dataset(d) for d in (tiny3_dataset_dir, tiny_dataset_dir))
  for split in two.splits:
    a, b = three.source(split), two.source(split)
    assert len(a) == len(b)
    for i in (0, len(a) - 1):
      for key in ("tool", "finger", "grasp_id", "bubble", "gelslim", "gelslim_ref"):
        np.testing.assert_array_equal(a[i][key], b[i][key], err_msg=f"{split} {key}")
      assert a[i]["digit"].shape == (48, 36, 3)


def test_two_sensor_builds_without_a_sensor_list_still_open(tiny_dataset_dir, tmp_path):
  copy = tmp_path / "old"
  shutil.copytree(tiny_dataset_dir, copy)
  metadata = copy / "metadata.json"
  data = json.loads(metadata.read_text())
  data.pop("sensors")
  metadata.write_text(json.dumps(data))
  ds = dataset_lib.open_dataset(str(copy))
  assert ds.sensor_names == ("bubble", "gelslim")
  assert set(pipeline.preprocessed_split(ds, "train", 8)[0]) >= {"bubble", "gelslim"}


def test_a_sensor_list_disagreeing_with_the_registry_is_an_error(tiny_dataset_dir, tmp_path):
  copy = tmp_path / "bad"
  shutil.copytree(tiny_dataset_dir, copy)
  metadata = copy / "metadata.json"
  data = json.loads(metadata.read_text())
  data["sensors"][1]["rotate_k"] = 1
  metadata.write_text(json.dumps(data))
  with pytest.raises(dataset_lib.DatasetError, match=r"gelslim\) has rotate_k 1"):
    dataset_lib.open_dataset(str(copy))


# ---- Preprocessing ----

def test_digit_is_turned_a_quarter_into_the_bubble_frame():
  """A bright pixel at recorded (row 0, col W-1) (top right) lands, after one
  counter-clockwise quarter turn, at (row 0, col 0) of the turned (W, H) frame."""
  h, w = 8, 6
  frame = np.zeros((h, w, 3), np.uint8)
  frame[0, w - 1] = 255
  norm = preprocess.Normalisation.of(digit=((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)))
  x = preprocess.preprocess_sensor(sensors_lib.get("digit"), frame, np.zeros_like(frame),
                                   8, norm)
  # Resized (W, H) = (6, 8) -> 8 x 8: the spot stays in the top-left corner.
  assert x.shape == (8, 8, 3)
  assert np.unravel_index(np.argmax(x[..., 0]), (8, 8)) == (0, 0)


def test_legacy_sensors_preprocess_as_before():
  rng = np.random.default_rng(0)
  frame, ref = (rng.integers(0, 256, (12, 16, 3)).astype(np.uint8) for _ in range(2))
  norm = preprocess.Normalisation.of(bubble=(0.5, 2.0), gelslim=((0.1, 0.2, 0.3), (1, 2, 4)))
  # Written out: (frame - ref) / 255, rotated 180 degrees, then per-channel z-scores.
  want = ((frame.astype(np.float32) - ref) / 255)[::-1, ::-1]
  want = (want - np.array([0.1, 0.2, 0.3])) / np.array([1, 2, 4])
  gelslim, bubble = sensors_lib.get("gelslim"), sensors_lib.get("bubble")
  got = preprocess.preprocess_sensor(gelslim, frame, ref, 12, norm)  # 12 < 16: resized, so
  assert got.shape == (12, 12, 3)                       # compare the unresized path below.
  square = preprocess.preprocess_sensor(gelslim, frame[:, :12], ref[:, :12], 12, norm)
  np.testing.assert_allclose(square, want[:, 4:], rtol=1e-5, atol=1e-6)
  imprint = rng.normal(size=(10, 10)).astype(np.float32)
  np.testing.assert_allclose(preprocess.preprocess_sensor(bubble, imprint, None, 10, norm),
                             np.repeat(((imprint - 0.5) / 2.0)[..., None], 3, -1), rtol=1e-6)


# ---- Losses over chosen sensor pairs ----

def _unit(x):
  x = np.asarray(x, np.float64)
  return x / np.linalg.norm(x, axis=-1, keepdims=True)


def ref_pair_nt_xent(z, t, pairs):
  """Loops: anchor (i, p) has positives (i, q) for q paired with p, candidates (j, q)
  for q paired with p or q = p, (j, q) != (i, p), same-example unpaired left out."""
  z = _unit(z)
  n, k, _ = z.shape
  anchors = []
  for i, p in itertools.product(range(n), range(k)):
    positives = [q for q in range(k) if pairs[p][q]]
    if not positives:
      continue
    candidates = [(j, q) for j in range(n) for q in range(k)
                  if (j, q) != (i, p) and (pairs[p][q] or (q == p and j != i))]
    denominator = sum(np.exp(z[i, p] @ z[j, q] / t) for j, q in candidates)
    anchors.append(np.mean([-np.log(np.exp(z[i, p] @ z[i, q] / t) / denominator)
                            for q in positives]))
  return np.mean(anchors)


def ref_pair_clip(z, t, pairs):
  z = _unit(z)
  n, k, _ = z.shape
  per_pair = []
  for p, q in itertools.product(range(k), range(k)):
    if pairs[p][q]:
      per_pair.append(np.mean([-np.log(np.exp(z[i, p] @ z[i, q] / t) /
                                        sum(np.exp(z[i, p] @ z[j, q] / t) for j in range(n)))
                               for i in range(n)]))
  return np.mean(per_pair)


def test_pair_mask_parses_config_strings():
  mask = losses.pair_mask(THREE, "bubble-digit, gelslim-digit")
  np.testing.assert_array_equal(mask, [[0, 0, 1], [0, 0, 1], [1, 1, 0]])
  assert losses.pair_mask(THREE, "") is None
  for bad in ("bubble", "bubble-bubble", "bubble-tacto", "a-b-c"):
    with pytest.raises(ValueError, match="config.loss.pairs"):
      losses.pair_mask(THREE, bad)


@pytest.mark.parametrize("spec", ["bubble-digit,gelslim-digit", "bubble-gelslim", ""])
def test_pair_restricted_losses_match_numpy(spec):
  z = np.random.default_rng(1).normal(size=(5, 3, 4)).astype(np.float32)
  mask = losses.pair_mask(THREE, spec)
  full = ~np.eye(3, dtype=bool)
  pairs = full if mask is None else mask
  got = losses.contrastive_loss("nt_xent", z, 0.3, pairs=mask)
  np.testing.assert_allclose(got, ref_pair_nt_xent(z, 0.3, pairs), rtol=2e-5)
  got = losses.contrastive_loss("clip_infonce", z, 0.3, pairs=mask)
  np.testing.assert_allclose(got, ref_pair_clip(z, 0.3, pairs), rtol=2e-5)
  if mask is None:  # All pairs: the K-sensor losses themselves.
    np.testing.assert_allclose(losses.multi_sensor_nt_xent(z, 0.3, pairs=full),
                               losses.multi_sensor_nt_xent(z, 0.3), rtol=1e-6)


def test_pairs_and_negative_subsampling_do_not_combine():
  z = np.zeros((4, 3, 2), np.float32) + 1
  with pytest.raises(ValueError, match="cannot be combined"):
    losses.contrastive_loss("nt_xent", z, 0.5, num_negatives=2, rng=jax.random.key(0),
                            pairs=losses.pair_mask(THREE, "bubble-digit"))


# ---- Training and evaluating with three sensors ----


def test_raw_digit_frames_get_the_training_preprocessing(tiny3_dataset_dir):
  from cttp_jax.data import frames  # pylint: disable=g-import-not-at-top
  ds = dataset_lib.open_dataset(tiny3_dataset_dir)
  description = pipeline.describe_preprocessing(ds, 16)
  assert description["sensors"] == list(THREE) and description["digit"]["rotate_k"] == 1
  raw = ds.source("unseen_grasps_test")[3]
  got = frames.prepare("digit", raw["digit"], raw["digit_ref"], description)
  want = pipeline.preprocessed_split(ds, "unseen_grasps_test", 16)[3]["digit"]
  np.testing.assert_allclose(got[0], want, rtol=1e-6, atol=1e-6)
  with pytest.raises(frames.FrameError, match="reference: DIGIT frames need"):
    frames.prepare("digit", raw["digit"], None, description)
  with pytest.raises(frames.FrameError, match="not one of the run's sensors"):
    frames.prepare("tacto", raw["digit"], None, description)


def test_configs_naming_absent_sensors_or_bad_pairs_are_refused(tiny_dataset_dir, tmp_path):
  from cttp_jax.configs import tiny3  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import config_checks  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import cttp  # pylint: disable=g-import-not-at-top
  config = tiny3.get_config()
  config.data.dir = tiny_dataset_dir  # Two sensors: no DIGIT to train on.
  config.loss.pairs = "bubble-tacto"
  with pytest.raises(ValueError, match="config.loss.pairs: 'bubble-tacto'"):
    config_checks.check_config(config)
  config.loss.pairs = "bubble-digit"
  config.loss.num_negatives = 4
  with pytest.raises(ValueError, match="cannot be combined"):
    config_checks.check_config(config)
  config.loss.num_negatives = 0
  with pytest.raises(ValueError, match=r"config.model.sensors has \['digit'\]"):
    cttp.train(config, str(tmp_path / "run"))
