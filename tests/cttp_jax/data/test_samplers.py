"""The batch samplers (cttp_jax/data/samplers.py) and the per-sensor view augmentation,
checked by their properties against plain numpy, and in the pipeline."""

from __future__ import annotations

import collections

import cv2
import numpy as np
import pytest

from cttp_jax.data import pipeline
from cttp_jax.data import preprocess
from cttp_jax.data import samplers


def _labels(n=400, tools=9, seed=0):
  """A grid like the simulator's: theta in 3-degree steps, y and z in {-5, 5}, two fingers."""
  rng = np.random.default_rng(seed)
  pose = np.stack([rng.choice([-5.0, 5.0], n), rng.choice([-5.0, 5.0], n),
                   rng.choice(np.arange(-30, 30, 3.0), n)], axis=1)
  return {"tool": rng.integers(tools, size=n), "finger": rng.integers(2, size=n), "pose": pose,
          "grasp_id": np.arange(n)}


def _beside_another_tool(labels, order, batch) -> int:
  """Pairs whose batch holds another tool at the same pose bin (written out)."""
  count = 0
  for b in order.reshape(-1, batch):
    by_bin = collections.defaultdict(list)
    for i in b:
      by_bin[_bin_key(labels, i)].append(labels["tool"][i])
    count += sum(len(t) for t in by_bin.values() if len(set(t)) > 1)
  return count


GROUPED = samplers.SamplerConfig(name="pose_grouped", group_size=4, mix=0.25)


def _bin_key(labels, i):
  return (int(labels["finger"][i]), *np.round(labels["pose"][i], 6))


def test_pose_grouped_batches_hold_groups_of_different_tools_at_one_pose():
  labels, batch = _labels(), 32
  order = samplers.epoch_order(labels, batch, GROUPED, seed=1, epoch=0)
  assert len(order) % batch == 0 and len(set(order.tolist())) == len(order)  # Each pair once.
  assert len(order) >= 0.8 * len(labels["tool"])
  # Random batches of 32 from 80 bins put few pairs beside another tool at their pose;
  # grouped ones most of the grouped share (1 - mix).
  random_order = np.random.default_rng(0).permutation(len(labels["tool"]))[:len(order)]
  assert _beside_another_tool(labels, order, batch) > 0.5 * len(order) > \
      2 * _beside_another_tool(labels, random_order, batch)


def test_groups_hold_one_pose_bin_and_respect_the_size():
  labels = _labels()
  rng = np.random.default_rng(0)
  bins = samplers.pose_bins(labels, GROUPED)
  members = np.flatnonzero(bins == bins[0])
  groups = samplers._deal_groups(members, 3, rng)  # pylint: disable=protected-access
  assert sorted(np.concatenate(groups).tolist()) == sorted(members.tolist())  # Each pair once.
  assert all(len(g) <= 3 for g in groups) and sum(len(g) == 1 for g in groups) <= 1


def _tool_reading_deal(members, tools, size, rng):
  """The sampler's grouping before it was made tool-blind (it dealt each bin into
  groups of distinct tools), kept here as the reference for grid-pose data."""
  by_tool = {}
  for i in rng.permutation(members):
    by_tool.setdefault(int(tools[i]), []).append(int(i))
  groups = []
  while True:
    alive = [t for t in by_tool if by_tool[t]]
    if len(alive) < 2:
      break
    chosen = rng.permutation(np.asarray(alive))[:size]
    groups.append(np.asarray([by_tool[int(t)].pop() for t in chosen]))
  return groups + [np.asarray([i]) for t in by_tool for i in by_tool[t]]


def _grid_labels(tools=9, positions=4, angles=7):
  """The simulator's design: every tool at every commanded pose, both fingers."""
  rows = [(t, f, g) for t in range(tools) for g in range(positions * angles) for f in (0, 1)]
  tool, finger, grasp = (np.asarray(c) for c in zip(*rows))
  pose = np.stack([(grasp // angles) * 2.5 - 5.0, np.zeros(len(grasp)),
                   (grasp % angles) * 3.0 - 9.0], axis=1)
  return {"tool": tool, "finger": finger, "grasp_id": grasp, "pose": pose}


def test_tool_blind_grouping_equals_the_tool_reading_one_on_grid_poses(monkeypatch):
  """On the simulator's grid a bin holds one pair per tool, so the tool-blind sampler
  gives exactly the batches of the old, tool-reading one (the runs and goldens made
  with it stand); it is handed the sampler's labels only, without the tool."""
  labels = _grid_labels()
  blind = {k: labels[k] for k in samplers.LABELS}
  sampler = samplers.SamplerConfig(name="pose_grouped", group_size=8, mix=0.25)
  new = [samplers.epoch_order(blind, 32, sampler, seed=s, epoch=e) for s, e in ((42, 0), (43, 3))]
  monkeypatch.setattr(samplers, "_deal_groups",
                      lambda members, size, rng: _tool_reading_deal(members, labels["tool"], size, rng))
  old = [samplers.epoch_order(blind, 32, sampler, seed=s, epoch=e) for s, e in ((42, 0), (43, 3))]
  for a, b in zip(new, old):
    np.testing.assert_array_equal(a, b)


def test_measured_poses_group_like_poses_or_fail_naming_the_split():
  """Poses with noise (measured, not commanded) still bin with their neighbours; poses
  that never repeat at this width fail before training, naming the split, the bins and
  a width that would group them."""
  labels = _grid_labels()
  rng = np.random.default_rng(0)
  noisy = dict(labels, pose=labels["pose"] + rng.normal(0, 0.1, labels["pose"].shape))
  sampler = samplers.SamplerConfig(name="pose_grouped", group_size=8, mix=0.0)
  samplers.check_groupable(noisy, sampler, 32, "DATA split 'train'")
  order = samplers.epoch_order(noisy, 32, sampler, seed=0, epoch=0)
  widths = np.asarray([sampler.bin_y_mm, sampler.bin_z_mm, sampler.bin_theta_deg])
  bins = samplers.pose_bins(noisy, sampler)
  # Whole groups share a bin: consecutive pairs of one bin sit in the same batch, and a
  # bin spans less than one width on each axis.
  for b in order.reshape(-1, 32):
    for key in np.unique(bins[b]):
      members = b[bins[b] == key]
      assert np.all(np.ptp(noisy["pose"][members], axis=0) < widths)
  scattered = dict(labels, pose=rng.uniform(-30, 30, labels["pose"].shape))
  with pytest.raises(samplers.SamplerError,
                     match=r"DATA split 'train'.*pose bins.*share a bin.*bins \d+x as wide"):
    samplers.check_groupable(scattered, sampler, 32, "DATA split 'train'")


def test_authors_sampler_runs_the_six_loaders_in_turn():
  """Written out: the loaders are (finger, grasp index mod 3), right finger first; each
  loader's batches come together, shuffled, its last partial batch dropped."""
  labels = _grid_labels()
  blind = {k: labels[k] for k in samplers.LABELS}
  batch = 16
  order = samplers.epoch_order(blind, batch, samplers.SamplerConfig(name="authors"), 0, 0)
  loaders = [(f, t) for f in (0, 1) for t in range(3)]
  sizes = {(f, t): int(np.sum((labels["finger"] == f) & (labels["grasp_id"] % 3 == t)))
           for f, t in loaders}
  want = [(f, t) for f, t in loaders for _ in range(sizes[f, t] // batch)]
  got = [(int(labels["finger"][b[0]]), int(labels["grasp_id"][b[0]] % 3))
         for b in order.reshape(-1, batch)]
  assert got == want
  for b, (f, t) in zip(order.reshape(-1, batch), got):
    assert set(labels["finger"][b].tolist()) == {f} and set((labels["grasp_id"][b] % 3).tolist()) == {t}
  assert len(set(order.tolist())) == len(order)
  again = samplers.epoch_order(blind, batch, samplers.SamplerConfig(name="authors"), 0, 1)
  assert not np.array_equal(order, again)  # Reshuffled every epoch.


def test_orders_are_deterministic_per_seed_and_epoch():
  labels = _labels()
  a = samplers.epoch_order(labels, 16, GROUPED, seed=3, epoch=2)
  np.testing.assert_array_equal(a, samplers.epoch_order(labels, 16, GROUPED, seed=3, epoch=2))
  assert not np.array_equal(a, samplers.epoch_order(labels, 16, GROUPED, seed=3, epoch=3))
  assert not np.array_equal(a, samplers.epoch_order(labels, 16, GROUPED, seed=4, epoch=2))


def test_batch_blocks_are_the_small_batchs_batches_in_a_row():
  """batch_block 16 at batch 48: the epoch is batch 16's epoch (the same draws), cut to
  whole batches of 48, so every global batch is three of batch 16's batches."""
  labels = _labels()
  blocked = samplers.SamplerConfig(name="pose_grouped", group_size=4, mix=0.25, batch_block=16)
  small = samplers.epoch_order(labels, 16, GROUPED, seed=5, epoch=1)
  order = samplers.epoch_order(labels, 48, blocked, seed=5, epoch=1)
  assert len(order) == len(small) - len(small) % 48 and len(order) % 48 == 0
  np.testing.assert_array_equal(order, small[:len(order)])
  # Without blocks, batch 48 packs its own groups: another order.
  assert not np.array_equal(samplers.epoch_order(labels, 48, GROUPED, seed=5, epoch=1)[:48],
                            order[:48])
  with pytest.raises(samplers.SamplerError, match="batch_block is 16, which does not divide .* 40"):
    samplers.epoch_order(labels, 40, blocked, seed=5, epoch=1)
  with pytest.raises(samplers.SamplerError, match="only the pose_grouped sampler"):
    samplers.SamplerConfig.from_config({"name": "random", "batch_block": 16})
  with pytest.raises(samplers.SamplerError, match="batch_block must be an integer >= 0"):
    samplers.SamplerConfig.from_config({"name": "pose_grouped", "batch_block": -1})


def test_one_finger_batches_are_one_finger_each():
  labels = _labels()
  order = samplers.epoch_order(labels, 16, samplers.SamplerConfig(name="one_finger"), 0, 0)
  for b in order.reshape(-1, 16):
    assert len(set(labels["finger"][b].tolist())) == 1
  counts = np.bincount(labels["finger"])
  assert len(order) == sum(c - c % 16 for c in counts)


def test_ordered_epochs_index_stream_and_its_epochs():
  labels = _labels(n=100)
  parent = pipeline.grain.MapDataset.source(list(range(100)))
  ds = samplers.OrderedEpochs(parent, labels, 8, GROUPED, seed=0)
  length = ds.epoch_length
  first = [ds[i] for i in range(length)]
  assert len(set(first)) == length  # No pair twice within an epoch.
  second = [ds[length + i] for i in range(length)]
  assert first != second and len(set(second)) == length


def test_bad_sampler_settings_and_ungroupable_data_name_the_numbers():
  with pytest.raises(samplers.SamplerError, match="config.data.sampler.group_size"):
    samplers.SamplerConfig.from_config({"name": "pose_grouped", "group_size": 1})
  with pytest.raises(samplers.SamplerError, match="config.data.sampler.mix"):
    samplers.SamplerConfig.from_config({"name": "pose_grouped", "mix": 1.0})
  with pytest.raises(samplers.SamplerError, match="unknown keys"):
    samplers.SamplerConfig.from_config({"name": "pose_grouped", "group": 4})
  unique = dict(_labels(n=50), pose=np.stack([np.arange(50.0) * 7] * 3, axis=1))
  with pytest.raises(samplers.SamplerError, match=r"DATA split 'train'.*0% of the 50 pairs"):
    samplers.check_groupable(unique, GROUPED, 16, "DATA split 'train'")
  with pytest.raises(samplers.SamplerError, match="needs a pose label"):
    samplers.check_groupable({"finger": np.zeros(5)}, GROUPED, 4, "DATA")
  with pytest.raises(samplers.SamplerError, match="one finger"):
    samplers.check_groupable(_labels(n=20), samplers.SamplerConfig(name="one_finger"), 64, "DATA")
  with pytest.raises(samplers.SamplerError, match=r"one third of the grasps.*\[\d+, \d+"):
    samplers.check_groupable(_labels(n=60), samplers.SamplerConfig(name="authors"), 16, "DATA")


def test_view_transform_matches_a_rotation_written_out():
  """The affine matrix against the rotation-about-the-centre formula, and the warp moves
  a single bright pixel where that formula says."""
  size, angle, scale, shift = 33, 30.0, 1.2, (0.1, -0.05)
  m = preprocess.view_transform(size, shift, angle, scale)
  c = (size - 1) / 2
  a = np.deg2rad(angle)
  rot = scale * np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
  want = np.concatenate([rot, (np.array([c, c]) - rot @ np.array([c, c])
                               + np.array(shift) * size)[:, None]], axis=1)
  np.testing.assert_allclose(m, want, atol=1e-9)
  x = np.zeros((size, size, 3), np.float32)
  x[16, 22] = 1.0  # (row y, column x)
  out = cv2.warpAffine(x, m, (size, size), flags=cv2.INTER_LINEAR)
  y, xx = np.unravel_index(np.argmax(out[..., 0]), out.shape[:2])
  tx, ty = want @ np.array([22, 16, 1.0])
  assert abs(xx - tx) <= 1 and abs(y - ty) <= 1


def test_views_are_augmented_independently_and_ranges_are_checked():
  aug = preprocess.IndependentViewAugment(shift=0.1, rotate_deg=20.0, scale=0.1)
  base = np.random.default_rng(0).normal(size=(16, 16, 3)).astype(np.float32)
  out = aug.random_map({"bubble": base, "gelslim": base.copy(), "tool": np.int32(1)},
                       np.random.default_rng(1))
  assert out["bubble"].shape == base.shape and out["bubble"].dtype == np.float32
  assert not np.allclose(out["bubble"], out["gelslim"])  # Each sensor its own draw.
  assert out["tool"] == 1
  assert preprocess.check_view_augment({"shift": 0.1}) == {"shift": 0.1, "rotate_deg": 0.0,
                                                           "scale": 0.0}
  with pytest.raises(ValueError, match=r"config.data.view_augment.rotate_deg must be a number "
                                       r"in \[0.0, 180.0\], got 200"):
    preprocess.check_view_augment({"rotate_deg": 200})
  with pytest.raises(ValueError, match="unknown keys"):
    preprocess.check_view_augment({"shear": 0.1})


def test_grouped_pipeline_resumes_exactly(tiny_dataset_dir):
  """The pipeline with the pose_grouped sampler and view augmentation: a restored
  iterator continues with exactly the batches of an uninterrupted one."""
  from cttp_jax.data import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  config = pipeline.InputConfig(
      image_size=16, global_batch_size=16, seed=3,
      sampler=samplers.SamplerConfig(name="pose_grouped", group_size=4, mix=0.25,
                                     bin_y_mm=20.0, bin_z_mm=20.0, bin_theta_deg=10.0),
      view_augment=(("rotate_deg", 10.0), ("scale", 0.0), ("shift", 0.05)))
  it = iter(pipeline.train_dataset(ds, "train", config))
  for _ in range(3):
    next(it)
  state = it.get_state()
  want = [next(it) for _ in range(2)]
  again = iter(pipeline.train_dataset(ds, "train", config))
  again.set_state(state)
  for a, b in zip(want, [next(again) for _ in range(2)]):
    for key in ("bubble", "gelslim", "tool", "pose"):
      np.testing.assert_array_equal(a[key], b[key])


@pytest.mark.parametrize("sampler", ["pose_grouped", "authors", "random"])
def test_pretraining_runs_with_no_tool_label_anywhere(tiny_dataset_dir, tmp_path, monkeypatch,
                                                      sampler):
  """Label-free, shown: every preprocessed example loses its tool label, so any read of
  it in the sampler, the pipeline or the step would fail; the run trains all the same,
  and its batches hold only the step's fields."""
  from cttp_jax.configs import tiny  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import cttp  # pylint: disable=g-import-not-at-top
  pipeline._cached_split.cache_clear()  # pylint: disable=protected-access
  real_map = preprocess.Preprocess.map

  def without_tool(self, example):
    out = real_map(self, example)
    del out["tool"]
    return out

  monkeypatch.setattr(preprocess.Preprocess, "map", without_tool)
  config = tiny.get_config("num_examples=48")
  config.data.dir = tiny_dataset_dir
  config.data.sampler = dict(config.data.sampler, name=sampler, bin_y_mm=20.0, bin_z_mm=20.0,
                             bin_theta_deg=10.0)
  try:
    summary = cttp.train(config, str(tmp_path / "run"))
    assert summary["steps"] == 3 and np.isfinite(summary["final_loss"])
  finally:
    pipeline._cached_split.cache_clear()  # pylint: disable=protected-access


def test_training_batches_keep_only_the_steps_fields(tiny_dataset_dir):
  from cttp_jax.data import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  config = pipeline.InputConfig(image_size=16, global_batch_size=16, fields=("bubble", "gelslim"),
                                sampler=samplers.SamplerConfig(name="authors"))
  batch = next(iter(pipeline.train_dataset(ds, "train", config)))
  assert set(batch) == {"bubble", "gelslim"} and batch["bubble"].shape[0] == 16
