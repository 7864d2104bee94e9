"""Reading a built dataset: opening by directory, statistics, preprocessing,
the grain training pipeline (determinism, resumption, sharding), eval batches."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import pipeline
from cttp_jax.data import preprocess
from cttp_jax.data import stats as stats_lib
from data_prep import sensors as sensors_lib
from data_prep.simulator import bubble as bubble_lib
from data_prep.simulator import contact as contact_lib
from data_prep.simulator import gelslim as gelslim_lib
from data_prep.simulator import presets
from data_prep.simulator import tools as tools_lib

SIZE = 32


def test_open_by_directory(tiny_dataset_dir, tmp_path):
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  parent = os.path.dirname(os.path.dirname(tiny_dataset_dir))  # data_dir/synthetic_touch
  assert dataset_lib.open_dataset(parent).directory == ds.directory
  assert len(ds.tool_names) == 12
  with pytest.raises(dataset_lib.DatasetError, match="does not exist"):
    dataset_lib.open_dataset(str(tmp_path / "missing"))
  with pytest.raises(dataset_lib.DatasetError, match="No built dataset"):
    dataset_lib.open_dataset(str(tmp_path))
  with pytest.raises(dataset_lib.DatasetError, match="has no split 'validation'"):
    ds.source("validation")


def _all_train(ds):
  source = ds.source("train")
  return [source[i] for i in range(len(source))]


def test_statistics_match_numpy_over_the_train_split(tiny_dataset_dir):
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  stats = stats_lib.load_or_compute_stats(ds)
  examples = _all_train(ds)  # 594 < 2000: the statistics use every example.
  bubbles = np.stack([e["bubble"] for e in examples]).astype(np.float64)
  diffs = np.stack([(e["gelslim"].astype(np.float64) - e["gelslim_ref"]) / 255
                    for e in examples])
  assert stats["bubble_mean"] == pytest.approx(bubbles.mean(), rel=1e-6)
  assert stats["bubble_std"] == pytest.approx(bubbles.std(), rel=1e-6)
  np.testing.assert_allclose(stats["gelslim_mean"], diffs.mean(axis=(0, 1, 2)), rtol=1e-6)
  np.testing.assert_allclose(stats["gelslim_std"], diffs.std(axis=(0, 1, 2)), rtol=1e-6)


def test_corrupt_statistics_file_is_reported(tiny_dataset_dir, tmp_path):
  import shutil
  copy = tmp_path / "copy"
  shutil.copytree(tiny_dataset_dir, copy)
  (copy / stats_lib.STATS_FILE).write_text("{not json")
  with pytest.raises(dataset_lib.DatasetError, match="corrupt statistics"):
    stats_lib.load_or_compute_stats(dataset_lib.open_dataset(str(copy)))
  (copy / stats_lib.STATS_FILE).write_text('{"bubble_mean": 0, "bubble_std": 0, '
                                            '"gelslim_mean": [0,0,0], "gelslim_std": [1,1,1]}')
  with pytest.raises(dataset_lib.DatasetError, match="field 'bubble_std' must be positive"):
    stats_lib.load_or_compute_stats(dataset_lib.open_dataset(str(copy)))


def test_batches_shapes_dtypes_and_normalisation(tiny_dataset_dir):
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  config = pipeline.InputConfig(image_size=SIZE, global_batch_size=64)
  it = iter(pipeline.train_dataset(ds, "train", config, num_epochs=1))
  batches = list(it)
  assert len(batches) == ds.num_examples("train") // 64
  b = batches[0]
  assert b["bubble"].shape == (64, SIZE, SIZE, 3) and b["bubble"].dtype == np.float32
  assert b["gelslim"].shape == (64, SIZE, SIZE, 3) and b["gelslim"].dtype == np.float32
  assert b["pose"].shape == (64, 3) and b["tool"].dtype == np.int32
  np.testing.assert_array_equal(b["bubble"][..., 0], b["bubble"][..., 2])  # Repeated channel.
  bubble = np.concatenate([x["bubble"] for x in batches])
  gelslim = np.concatenate([x["gelslim"] for x in batches])
  # Normalised with train statistics; resizing averages away some noise, so
  # the std falls a little below 1.
  assert abs(bubble.mean()) < 0.05 and 0.8 < bubble.std() < 1.05
  assert np.all(np.abs(gelslim.mean(axis=(0, 1, 2))) < 0.05)
  assert np.all((gelslim.std(axis=(0, 1, 2)) > 0.5) & (gelslim.std(axis=(0, 1, 2)) < 1.05))


def test_gelslim_is_rotated_into_the_bubble_frame():
  """A rod pressed right of centre must appear right of centre in both inputs."""
  full = presets.get_preset("full")
  contact = contact_lib.Contact(tool=tools_lib.get_tool("pattern_31_rod"), y_mm=5.0, z_mm=3.0,
                                theta_deg=0.0, finger=0)
  rng = np.random.default_rng(0)
  imprint = bubble_lib.render(contact, full.bubble_press_mm, rng, full.bubble)
  frame = gelslim_lib.render(contact, full.gelslim_press_mm, np.random.default_rng(1), full.gelslim)
  # As reference, the same capture with nothing in view: the diff then holds
  # only the rod (a session reference leaves marker residue everywhere).
  ref = gelslim_lib.render(dataclasses.replace(contact, y_mm=300.0), full.gelslim_press_mm,
                           np.random.default_rng(1), full.gelslim)
  identity = preprocess.Normalisation.of(bubble=(0.0, 1.0), gelslim=((0.0,) * 3, (1.0,) * 3))
  size = 64
  b = preprocess.preprocess_sensor(sensors_lib.get("bubble"), imprint, None, size,
                                    identity)[..., 0]
  g = np.abs(preprocess.preprocess_sensor(sensors_lib.get("gelslim"), frame, ref, size,
                                        identity)).sum(-1)
  cols = np.arange(size) - (size - 1) / 2
  b_col = (b * (b > 0.6 * b.max())).sum(0) @ cols / (b * (b > 0.6 * b.max())).sum()
  g_col = (g * (g > 0.15)).sum(0) @ cols / (g * (g > 0.15)).sum()
  # In mm from each image's centre: each spans its own sensor's field of view,
  # and the Bubble's centre sits right of the grasp centre (the GelSlim's).
  b_mm = b_col * full.bubble.grid.extent_mm[1] / size
  g_mm = g_col * full.gelslim.grid.extent_mm[1] / size
  assert b_mm == pytest.approx(5.0 - full.bubble.centre_mm[0][0], abs=1.0)
  assert g_mm == pytest.approx(5.0, abs=0.5)


def _keys(batch):
  return set(zip(batch["tool"].tolist(), batch["finger"].tolist(), batch["grasp_id"].tolist()))


def test_shuffle_is_seeded_and_reshuffles_every_epoch(tiny_dataset_dir):
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  steps = ds.num_examples("train") // 64
  config = pipeline.InputConfig(image_size=SIZE, global_batch_size=64, seed=3)
  a = list(pipeline.train_dataset(ds, "train", config, num_epochs=2))
  b = list(pipeline.train_dataset(ds, "train", config, num_epochs=2))
  for x, y in zip(a, b):
    np.testing.assert_array_equal(x["gelslim"], y["gelslim"])
  assert _keys(a[0]) != _keys(a[steps])  # Epoch 2 is ordered differently.
  other = next(iter(pipeline.train_dataset(ds, "train", pipeline.InputConfig(
      image_size=SIZE, global_batch_size=64, seed=4))))
  assert _keys(other) != _keys(a[0])


def test_iterator_state_restores_exactly(tiny_dataset_dir):
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  config = pipeline.InputConfig(image_size=SIZE, global_batch_size=32)
  it = iter(pipeline.train_dataset(ds, "train", config))
  for _ in range(5):
    next(it)
  state = it.get_state()
  expected = [next(it) for _ in range(3)]
  resumed = iter(pipeline.train_dataset(ds, "train", config))
  resumed.set_state(state)
  for want in expected:
    got = next(resumed)
    for key in want:
      np.testing.assert_array_equal(got[key], want[key])


def test_process_shards_make_up_the_global_batch(tiny_dataset_dir):
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  config = pipeline.InputConfig(image_size=SIZE, global_batch_size=32)
  whole = next(iter(pipeline.train_dataset(ds, "train", config)))
  parts = [next(iter(pipeline.train_dataset(ds, "train", config, process_index=p,
                                             process_count=2))) for p in range(2)]
  assert all(len(p["tool"]) == 16 for p in parts)
  assert _keys(parts[0]) | _keys(parts[1]) == _keys(whole)
  assert not _keys(parts[0]) & _keys(parts[1])
  with pytest.raises(ValueError, match="not divisible by the number of JAX processes"):
    pipeline.train_dataset(ds, "train", config, process_index=0, process_count=3)


def test_paired_augmentation_transforms_both_sensors_alike():
  x = np.random.default_rng(0).normal(size=(8, 8, 3)).astype(np.float32)
  augment = preprocess.PairedAugment()
  changed = 0
  for seed in range(8):
    out = augment.random_map({"bubble": x, "gelslim": x.copy(), "tool": 1},
                             np.random.default_rng(seed))
    np.testing.assert_array_equal(out["bubble"], out["gelslim"])
    changed += not np.array_equal(out["bubble"], x)
  assert changed >= 4


def test_eval_batches_cover_the_split_once(tiny_dataset_dir):
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  n = ds.num_examples("unseen_grasps_val")
  seen, total = [], 0
  for batch, valid in pipeline.eval_batches(ds, "unseen_grasps_val", SIZE, batch_size=20):
    assert batch["bubble"].shape[0] == 20
    seen += list(zip(batch["tool"][:valid].tolist(), batch["finger"][:valid].tolist(),
                     batch["grasp_id"][:valid].tolist()))
    total += valid
  assert total == n == len(set(seen))


def test_bad_input_config_values():
  with pytest.raises(ValueError, match="image_size must be a positive integer"):
    pipeline.InputConfig(image_size=0, global_batch_size=8)
  with pytest.raises(ValueError, match="global_batch_size must be a positive integer"):
    pipeline.InputConfig(image_size=32, global_batch_size=-4)
  with pytest.raises(ValueError, match="cache_dtype must be one of"):
    pipeline.InputConfig(image_size=32, global_batch_size=8, cache_dtype="int8")


@pytest.mark.parametrize("dtype,tolerance", [("float32", 0.0), ("float16", 2 ** -11),
                                             ("bfloat16", 2 ** -8)])
def test_compact_cache_gives_back_the_preprocessed_examples(tiny_dataset_dir, dtype, tolerance):
  """Against the uncached pipeline (every example preprocessed on access): exact for
  float32, within the 16-bit type's relative rounding otherwise; the Bubble's three
  equal channels are held once."""
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  fresh = pipeline.preprocessed_split(ds, "unseen_grasps_val", SIZE, cache=False)
  cached = pipeline.preprocessed_split(ds, "unseen_grasps_val", SIZE, cache_dtype=dtype)
  assert len(fresh) == len(cached)
  for i in (0, len(fresh) // 2, len(fresh) - 1):
    want, got = fresh[i], cached[i]
    assert set(want) == set(got)
    for key in want:
      assert got[key].shape == np.shape(want[key]) and got[key].dtype == np.asarray(want[key]).dtype
      np.testing.assert_allclose(got[key], want[key], rtol=tolerance, atol=1e-30 + tolerance * 1e-3)
  store = pipeline._cached_split(ds, "unseen_grasps_val", SIZE, dtype)
  bytes_per = np.dtype(pipeline._storage_dtype(dtype)).itemsize
  images = len(fresh) * SIZE * SIZE * bytes_per * (1 + 3)  # Bubble 1 channel, GelSlim 3.
  assert images <= store.nbytes < images + len(fresh) * 64


def test_cache_widens_a_sensor_whose_channels_stop_being_equal():
  first = {"x": np.ones((2, 2, 3), np.float32), "tool": np.int32(0)}
  store = pipeline._StackedExamples(first, 2)
  second = np.arange(12, dtype=np.float32).reshape(2, 2, 3)
  store[1] = {"x": second, "tool": np.int32(1)}
  np.testing.assert_array_equal(store[0]["x"], first["x"])
  np.testing.assert_array_equal(store[1]["x"], second)
