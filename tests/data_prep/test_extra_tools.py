"""The pretraining-only tools (data_prep/simulator/tools.py EXTRA_TOOLS) and the `*_tools`
datasets that carry them in a split of their own."""

from __future__ import annotations

import numpy as np
import pytest

from data_prep import touch2touch_layout as layout
from data_prep.simulator import presets
from data_prep.simulator import tools as tools_lib
from data_prep.validation import same_splits


def test_extra_tools_are_new_and_keep_the_twelve_labels():
  names = tools_lib.EXTRA_TOOL_NAMES
  assert len(set(names)) == len(names) == 9
  assert not set(names) & set(layout.KNOWN_TOOLS)
  assert [tools_lib.tool_index(n) for n in tools_lib.TOOL_NAMES] == list(range(12))
  assert [tools_lib.tool_index(n) for n in names] == list(range(12, 21))
  with pytest.raises(ValueError, match="pattern_99.*known tools"):
    tools_lib.tool_index("pattern_99")


def test_no_extra_tool_is_a_variant_of_an_unseen_tools_family():
  unseen = [tools_lib.get_tool(n) for n in tools_lib.UNSEEN_TOOLS]
  for tool in tools_lib.EXTRA_TOOLS:
    assert tool.family not in {"dots", "ring"}
    assert not any(tool.family == u.family and tool.kind == u.kind and tool.num_lines == u.num_lines
                   for u in unseen), tool.name


def _reference_polyline_distance(s, t, points, samples=4001):
  """Brute force: the nearest of many points along each segment."""
  u = np.linspace(0.0, 1.0, samples)
  along = np.concatenate([np.stack([s0 + u * (s1 - s0), t0 + u * (t1 - t0)], 1)
                          for (s0, t0), (s1, t1) in zip(points[:-1], points[1:])])
  d = np.hypot(s[..., None] - along[:, 0], t[..., None] - along[:, 1])
  return d.min(-1)


@pytest.mark.parametrize("name", [t.name for t in tools_lib.EXTRA_TOOLS if t.family == "polyline"])
def test_polyline_relief_against_a_brute_force_distance(name):
  tool = tools_lib.get_tool(name)
  rng = np.random.default_rng(0)
  s, t = rng.uniform(-12, 12, (2, 300)).astype(np.float32)
  got = tools_lib._polyline_distance(s, t, tool.points)  # pylint: disable=protected-access
  np.testing.assert_allclose(got, _reference_polyline_distance(s, t, tool.points), atol=0.02)
  # On the centre-line the ridge stands its full height above the flat face.
  (s0, t0), (s1, t1) = tool.points[:2]
  height, inside = tools_lib.face_relief(tool, np.float32([tools_lib.PATTERN_S + (s0 + s1) / 2]),
                                         np.float32([(t0 + t1) / 2]))
  assert inside.all() and height[0] == pytest.approx(tools_lib.RIDGE_HEIGHT, abs=0.3)


def test_a_polyline_needs_two_points():
  tool = tools_lib.Tool("extra_bad", "polyline", points=((0.0, 0.0),))
  with pytest.raises(ValueError, match="extra_bad.*2 or more points"):
    tools_lib.face_relief(tool, np.zeros(3), np.zeros(3))


def test_presets_with_extra_tools_render_as_their_base():
  for name, base in presets.WITH_EXTRA_TOOLS.items():
    assert presets.get_preset(name) == presets.get_preset(base)
    assert presets.extra_tools(name) == tools_lib.EXTRA_TOOL_NAMES
    assert presets.extra_tools(base) == ()


def test_tiny_tools_keeps_tinys_splits_bit_for_bit(tiny_dataset_dir, tiny_tools_dataset_dir):
  from cttp_jax.data import dataset as dataset_lib
  tiny = dataset_lib.open_dataset(tiny_dataset_dir)
  tools = dataset_lib.open_dataset(tiny_tools_dataset_dir)
  extra = presets.EXTRA_TOOLS_SPLIT
  assert set(tools.splits) == set(tiny.splits) | {extra}
  assert tools.tool_names == tiny.tool_names + tools_lib.EXTRA_TOOL_NAMES
  for split in tiny.splits:
    a, b = tiny.source(split), tools.source(split)
    assert len(a) == len(b), split
    assert same_splits.first_difference(a, b, split) is None
    for i in (0, len(a) - 1):  # And directly: images and labels of its first and last rows.
      for key in ("bubble", "gelslim", "tool", "grasp_id"):
        np.testing.assert_array_equal(np.asarray(a[i][key]), np.asarray(b[i][key]))
  rows = tools.source(extra)
  grasps = presets.get_preset("tiny").num_grasps
  assert len(rows) == 2 * 9 * grasps  # Every grasp of each extra tool, both fingers.
  labels = {int(rows[i]["tool"]) for i in range(len(rows))}
  assert labels == set(range(12, 21))
  assert tools.num_examples(f"train+{extra}") == tiny.num_examples("train") + len(rows)


def test_same_splits_names_the_first_difference(tiny_dataset_dir, tiny_tools_dataset_dir, capsys):
  assert same_splits.main([tiny_dataset_dir, tiny_tools_dataset_dir, "--splits", "unseen_tools_val"]) == 0
  assert "same      unseen_tools_val: 126 rows" in capsys.readouterr().out
  from cttp_jax.data import dataset as dataset_lib
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  found = same_splits.first_difference(ds.source("unseen_tools_val"), ds.source("unseen_tools_test"),
                                       "unseen_tools")
  assert found and found.startswith("unseen_tools row 0: field")
  with pytest.raises(SystemExit):
    same_splits.main([tiny_dataset_dir, tiny_tools_dataset_dir, "--splits", "extra_tools_train"])
  assert "extra_tools_train not in both datasets" in capsys.readouterr().err


def test_a_union_naming_a_missing_split_is_a_clear_error(tiny_dataset_dir):
  from cttp_jax.data import dataset as dataset_lib
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  with pytest.raises(dataset_lib.DatasetError, match="no split 'extra_tools_train'.*in 'train\\+extra"):
    ds.num_examples("train+extra_tools_train")


def test_the_union_of_splits_reads_train_then_the_extra_tools(tiny_tools_dataset_dir):
  from cttp_jax.data import dataset as dataset_lib
  from cttp_jax.data import pipeline
  ds = dataset_lib.open_dataset(tiny_tools_dataset_dir)
  union = f"train+{presets.EXTRA_TOOLS_SPLIT}"
  both = pipeline.split_labels(ds, union, 16, keys=("tool", "grasp_id"))
  train = pipeline.split_labels(ds, "train", 16, keys=("tool", "grasp_id"))
  extra = pipeline.split_labels(ds, presets.EXTRA_TOOLS_SPLIT, 16, keys=("tool", "grasp_id"))
  for key in ("tool", "grasp_id"):
    np.testing.assert_array_equal(both[key], np.concatenate([train[key], extra[key]]))
  assert set(np.unique(train["tool"])) <= set(range(12)) and set(np.unique(extra["tool"])) == set(range(12, 21))


def test_the_named_config_is_joint_bn_on_both_splits_for_the_nine_tool_pairs():
  from cttp_jax.configs import loader  # pylint: disable=g-import-not-at-top
  from cttp_jax.rundir import config_io  # pylint: disable=g-import-not-at-top
  tools = loader.load_config(loader.config_path("reference_pose_grouped_joint_bn_tools"), [])
  nine = loader.load_config(loader.config_path("reference_pose_grouped_joint_bn"), [])
  assert tools.data.train_split == "train+extra_tools_train"
  assert (tools.train.num_examples, tools.train.num_epochs) == (10 * 19_350, 0)
  strip = lambda c: {k: v for k, v in config_io.config_to_dict(c).items() if k not in ("train", "data")}
  assert strip(tools) == strip(nine)
  drop = lambda d: {k: v for k, v in d.items() if k != "train_split"}
  assert drop(config_io.config_to_dict(tools)["data"]) == drop(config_io.config_to_dict(nine)["data"])
  assert tools.train.global_batch_size == nine.train.global_batch_size == 128


def test_a_repeated_polyline_point_measures_from_that_point():
  s, t = np.float32([3.0, 0.0]), np.float32([4.0, 2.0])
  got = tools_lib._polyline_distance(s, t, ((0.0, 0.0), (0.0, 0.0), (0.0, 2.0)))  # pylint: disable=protected-access
  np.testing.assert_allclose(got, [np.hypot(3.0, 2.0), 0.0], atol=1e-6)
