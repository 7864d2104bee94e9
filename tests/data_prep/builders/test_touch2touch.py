"""The touch2touch builder on raw trees written here with torch, in the real format.

The main fixture is at the real resolution (140x175 Bubble, 320x427 GelSlim
stored as float32 0..255; the optional test/ files as uint8). File numbers are
squares (0, 1, 4, 9, 16, ..., 100, 121, ...), GelSlim numbers are one more than
the Bubble ones, and files are written in a shuffled order, so neither creation
order, name order nor equal numbers give the right pairs: only sorting by the
number and pairing by position does. Error cases use small trees at the tiny
preset's resolution, to stay fast.
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import shutil
import sys
import time
import warnings

import numpy as np
import pytest

from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import pipeline
from cttp_jax.data import stats as stats_lib
from data_prep import cli
from data_prep import data_warnings
from data_prep import norm_stats
from data_prep import records
from data_prep import splits as splits_lib
from data_prep import touch2touch_layout as layout
from data_prep.builders.touch2touch import touch2touch_dataset_builder as builder_lib
from data_prep.simulator import presets
from data_prep.simulator import simulate
from tests.data_prep.builders.test_synthetic_touch import assert_stats_match_numpy

torch = pytest.importorskip("torch")
tfds = pytest.importorskip("tensorflow_datasets")

FULL = presets.get_preset("full")
TINY = presets.get_preset("tiny")
TINY_SPEC = records.RecordSpec(bubble_shape=TINY.bubble.grid.shape,
                               gelslim_shape=TINY.gelslim.grid.shape)
# 32 seen grasps in all, so that every split of the recipe is non-empty.
SEEN = {"pattern_01_2_lines_angle_1": 24, "pattern_37": 8}
UNSEEN = "pattern_35"
NUM_UNSEEN_GRASPS = 6
EXTRA = {"train_only": ("pattern_01_2_lines_angle_1", 2), "test_only": ("pattern_36", 2)}
MAIN_SPLITS = ("train", "unseen_grasps_val", "unseen_grasps_test", "unseen_tools_val",
               "unseen_tools_test")


def bubble_number(position: int) -> int:
  return position * position


def gelslim_number(position: int) -> int:
  return position * position + 1


@dataclasses.dataclass
class Fixture:
  raw: str
  records: dict  # (group, tool, grasp_id) -> (bubble_record, gelslim_record)
  dataset_dir: str
  build_seconds: float


def write_tree(root: str, config, layout_items, gelslim_dtype="float32", seed=0) -> dict:
  """layout_items: [(group, tool, num_grasps)]. Returns the records by grasp id."""
  written, grasps = {}, []
  for group, tool, num in layout_items:
    for position in range(num):
      sim_grasp = position if group == layout.TRAIN else 30 + position  # Distinct poses.
      bubble, gelslim = simulate.simulate_grasp(config, tool, sim_grasp)
      written[(group, tool, position)] = (bubble, gelslim)
      grasps.append(layout.RawGrasp(tool, bubble, gelslim, index=bubble_number(position),
                                    gelslim_index=gelslim_number(position), group=group))
  random.Random(seed).shuffle(grasps)  # Creation order unrelated to the numbers.
  layout.write_raw_tree(grasps, root, gelslim_dtype)
  return written


def build(raw: str, data_dir: str, **kwargs) -> builder_lib.Builder:
  kwargs.setdefault("num_workers", 1)
  builder = builder_lib.Builder(data_dir=data_dir, **kwargs)
  builder.download_and_prepare(download_config=tfds.download.DownloadConfig(manual_dir=raw))
  return builder


@pytest.fixture(scope="module")
def full(tmp_path_factory) -> Fixture:
  root = tmp_path_factory.mktemp("touch2touch")
  raw = str(root / "raw")
  written = write_tree(raw, FULL, [(layout.TRAIN, t, n) for t, n in SEEN.items()]
                       + [(layout.TRAIN, UNSEEN, NUM_UNSEEN_GRASPS)])
  extra = [(group, tool, n) for group, (tool, n) in EXTRA.items()]
  written.update(write_tree(raw, FULL, extra, gelslim_dtype="uint8"))
  start = time.perf_counter()
  builder = build(raw, str(root / "tfds"))
  seconds = time.perf_counter() - start
  return Fixture(raw, written, os.fspath(builder.data_path), seconds)


@pytest.fixture(scope="module")
def full_examples(full) -> dict:
  return all_examples(full.dataset_dir)


def all_examples(directory: str) -> dict:
  """split -> [example] in dataset order."""
  ds = dataset_lib.open_dataset(directory)
  return {split: [ds.source(split)[i] for i in range(ds.num_examples(split))]
          for split in ds.splits}


def expected_pose(theta: float, x: float, y: float) -> dict:
  """docs/paper_settings.md §1, worked out by hand: the grasp in the object frame is (y, z) =
  (-x, -y) with angle theta; the label is its SE(2) inverse, angle -theta and
  translation -R(-theta) (-x, -y) = R(-theta) (x, y); mm and degrees."""
  c, s = np.cos(theta), np.sin(theta)
  return {"y_mm": 1e3 * (c * x + s * y), "z_mm": 1e3 * (-s * x + c * y),
          "theta_deg": -theta * 180 / np.pi}


def leftovers(data_dir) -> list[str]:
  """Any file, or incomplete/version folder, a failed build left behind."""
  out = []
  for root, dirs, files in os.walk(data_dir):
    out += [os.path.join(root, f) for f in files]
    out += [os.path.join(root, d) for d in dirs if d.startswith("incomplete") or d == "2.0.0"]
  return out


# --- Layout ---------------------------------------------------------------------


def test_file_numbers_sort_naturally():
  assert layout.file_index("data_12.pt") == 12
  assert layout.file_index("/x/pattern_05_3_lines_angle_2_data_7.pt") == 7
  names = ["data_100.pt", "data_9.pt", "data_12.pt", "data_10.pt"]
  assert layout.sort_by_index(names) == ["data_9.pt", "data_10.pt", "data_12.pt", "data_100.pt"]
  with pytest.raises(layout.LayoutError, match="same index 5"):
    layout.sort_by_index(["data_5.pt", "data_05.pt"])
  with pytest.raises(layout.LayoutError, match="data_x.pt: file name has no index"):
    layout.sort_by_index(["data_x.pt"])


def test_pairs_by_sorted_position(full):
  tree = layout.discover(full.raw)
  tool = "pattern_01_2_lines_angle_1"
  pairs = [p for p in tree.pairs_in(layout.TRAIN) if p.tool == tool]
  assert [p.grasp_id for p in pairs] == list(range(SEEN[tool]))
  for p in pairs:
    assert os.path.basename(p.bubble_path) == f"data_{bubble_number(p.grasp_id)}.pt"
    assert os.path.basename(p.gelslim_path) == f"data_{gelslim_number(p.grasp_id)}.pt"
  # The fixture really tests something: name order is not numeric order.
  names = os.listdir(layout.sensor_dir(full.raw, "bubbles", tool))
  assert sorted(names) != [os.path.basename(p) for p in layout.sort_by_index(names)]
  extra = tree.pairs_in("test_only")
  assert [(p.tool, p.grasp_id) for p in extra] == [("pattern_36", 0), ("pattern_36", 1)]
  assert os.path.basename(extra[1].gelslim_path) == "pattern_36_data_2.pt"


def test_missing_torch_gives_install_hint(monkeypatch):
  monkeypatch.setitem(sys.modules, "torch", None)
  with pytest.raises(ImportError, match=r"pip install -e \.\[touch2touch\]"):
    layout.require_torch()


# --- The built dataset ---------------------------------------------------------------


def test_every_field_equals_the_written_values(full, full_examples):
  examples = full_examples
  ds = dataset_lib.open_dataset(full.dataset_dir)
  num_pairs = sum(len(v) for v in examples.values())
  print(f"\ntouch2touch full-resolution build: {num_pairs} pairs in {full.build_seconds:.1f} s "
        f"-> {num_pairs / full.build_seconds:.1f} pairs/s (1 worker)")
  groups = {split: layout.TRAIN for split in MAIN_SPLITS}
  groups.update({f"extra_{g}": g for g in layout.EXTRA_GROUPS})
  seen = set()
  for split, exs in examples.items():
    for ex in exs:
      tool = ds.tool_names[int(ex["tool"])]
      finger, grasp = int(ex["finger"]), int(ex["grasp_id"])
      bubble, gelslim = full.records[(groups[split], tool, grasp)]
      seen.add((groups[split], tool, finger, grasp))
      np.testing.assert_array_equal(ex["bubble"], bubble["bubble_imprint"][finger, 0])
      np.testing.assert_array_equal(ex["bubble_ref"], bubble["bubble_depth_ref"][finger, 0])
      assert ex["gelslim"].dtype == np.uint8
      np.testing.assert_array_equal(ex["gelslim"], np.moveaxis(gelslim["gelslim"][finger], 0, -1))
      np.testing.assert_array_equal(ex["gelslim_ref"],
                                    np.moveaxis(gelslim["gelslim_ref"][finger], 0, -1))
      raw = ex["raw_pose"]
      for key, field in (("theta_rad", "theta"), ("x_m", "x"), ("y_m", "y")):
        assert raw[key] == bubble[field] == gelslim[field]
      np.testing.assert_array_equal(raw["bubble_tr_quat"], bubble["bubbles_tr_quat"][finger])
      np.testing.assert_array_equal(raw["gelslim_tr_quat"], gelslim["gelslim_tr_quat"][finger])
      np.testing.assert_array_equal(raw["finger_tr_quat"], bubble["finger_tr_quat"][finger])
      np.testing.assert_array_equal(raw["tool_tr_quat"], bubble["tool_tr_quat"])
      np.testing.assert_array_equal(raw["grasp_frame_quat"], bubble["grasp_frame_quat"])
      want = expected_pose(float(bubble["theta"]), float(bubble["x"]), float(bubble["y"]))
      for key, value in want.items():
        assert float(ex["pose"][key]) == pytest.approx(value, abs=1e-3), key
  # Every finger of every grasp written is in the dataset once.
  assert seen == {(g, t, f, i) for (g, t, i) in full.records for f in (0, 1)}
  assert num_pairs == 2 * len(full.records)


def test_split_counts_and_disjointness(full, full_examples):
  ds = dataset_lib.open_dataset(full.dataset_dir)
  assert set(ds.splits) == set(MAIN_SPLITS) | {"extra_train_only", "extra_test_only"}
  # By hand (docs/paper_settings.md §1): the 24 + 8 seen grasps, concatenated,
  # give subsets of 11, 11, 10 -> int(0.8 n) = 8, 8, 8 train, held out 3, 3, 2
  # -> 1, 1, 1 val and 2, 2, 1 test. The 6 unseen grasps: subsets of 2 -> 1 val,
  # 1 test each. Two fingers (examples) per grasp.
  want = {"train": 2 * 24, "unseen_grasps_val": 2 * 3, "unseen_grasps_test": 2 * 5,
          "unseen_tools_val": 2 * 3, "unseen_tools_test": 2 * 3,
          "extra_train_only": 2 * 2, "extra_test_only": 2 * 2}
  keys = {}
  for split, exs in full_examples.items():
    keys[split] = [(ds.tool_names[int(ex["tool"])], int(ex["finger"]), int(ex["grasp_id"]))
                   for ex in exs]
    assert len(keys[split]) == want[split], split
    assert len(set(keys[split])) == len(keys[split]), f"duplicates in {split}"
  main = [k for s in MAIN_SPLITS for k in keys[s]]
  assert len(set(main)) == len(main)  # Disjoint.
  assert set(main) == ({(t, f, g) for t, n in SEEN.items() for f in (0, 1) for g in range(n)}
                       | {(UNSEEN, f, g) for f in (0, 1) for g in range(NUM_UNSEEN_GRASPS)})
  for split in MAIN_SPLITS:
    tools = {k[0] for k in keys[split]}
    assert tools <= ({UNSEEN} if split.startswith("unseen_tools") else set(SEEN)), split
  assert {k[0] for k in keys["train"]} == set(SEEN)
  assert {k[0] for k in keys["extra_test_only"]} == {"pattern_36"}
  assert ds.metadata["tools_found"] == sorted({*SEEN, UNSEEN, "pattern_36"})
  assert ds.metadata["split_permutation"] == "torch" and ds.metadata["split_seed"] == 0
  report = json.load(open(os.path.join(full.dataset_dir, builder_lib.SKIP_REPORT)))
  assert report["num_skipped_files"] == 0 and report["skipped"] == []


def test_build_writes_the_statistics_of_its_train_split(full):
  ds = dataset_lib.open_dataset(full.dataset_dir)
  with open(os.path.join(ds.directory, stats_lib.STATS_FILE)) as f:
    written = json.load(f)
  assert_stats_match_numpy(written, ds)


def test_training_pipeline_reads_the_dataset(full):
  ds = dataset_lib.open_dataset(os.path.dirname(full.dataset_dir))  # A parent works too.
  config = pipeline.InputConfig(image_size=32, global_batch_size=8, num_threads=1, prefetch=1)
  batch = next(iter(pipeline.train_dataset(ds, "train", config, process_index=0,
                                           process_count=1)))
  assert len(batch) >= 2
  for value in batch.values():
    assert value.shape[0] == 8
  assert os.path.exists(os.path.join(ds.directory, "cttp_stats.json"))


# --- Bad files ---------------------------------------------------------------------------

BAD_TOOL = "pattern_32"  # Small trees: this seen tool x 6 grasps, pattern_36 x 2.
BAD_GRASP = 3


def small_tree(root) -> tuple[str, dict]:
  raw = os.path.join(root, "raw")
  written = write_tree(raw, TINY, [(layout.TRAIN, BAD_TOOL, 6), (layout.TRAIN, "pattern_36", 2)],
                       gelslim_dtype="uint8")
  return raw, written


def paths(raw, tool=BAD_TOOL, grasp=BAD_GRASP):
  return (layout.file_path(raw, "bubbles", tool, bubble_number(grasp)),
          layout.file_path(raw, "gelslims", tool, gelslim_number(grasp)))


def _rewrite(path, record, **changes):
  layout.write_record(path, {**{k: v for k, v in record.items() if k not in changes},
                             **{k: v for k, v in changes.items() if v is not None}})


def _nan_at(array, value=np.nan):
  array = np.array(array, np.float32)
  array.flat[7] = value
  return array


def _fractional_at(array):
  array = np.array(array, np.float32)
  array.flat[7] = 100.5
  return array


def _corrupt(path, record):
  del record
  with open(path, "r+b") as f:
    f.truncate(os.path.getsize(path) // 2)


# name -> (sensor of the bad file, how to break it, what the message must say)
BAD_FILES = {
    "missing_key": ("gelslim", lambda p, r: _rewrite(p, r, theta=None),
                    "missing field(s) theta"),
    "wrong_shape": ("bubble", lambda p, r: _rewrite(
        p, r, bubble_imprint=r["bubble_imprint"][..., :-1]), "field 'bubble_imprint' has shape"),
    "wrong_dtype": ("bubble", lambda p, r: _rewrite(p, r, K=np.ones((2, 3, 3), bool)),
                    "field 'K' has dtype bool"),
    "nan": ("bubble", lambda p, r: _rewrite(p, r, bubble_depth_ref=_nan_at(r["bubble_depth_ref"])),
            "field 'bubble_depth_ref' has 1 NaN/inf"),
    "inf": ("gelslim", lambda p, r: _rewrite(p, r, gelslim=_nan_at(r["gelslim"], np.inf)),
            "field 'gelslim' has 1 NaN/inf"),
    "fractional": ("gelslim", lambda p, r: _rewrite(p, r, gelslim_ref=_fractional_at(
        r["gelslim_ref"])), "field 'gelslim_ref' has 1 non-integer value(s) (e.g. 100.5)"),
    "pose_disagrees": ("gelslim", lambda p, r: _rewrite(p, r, x=np.float32(r["x"] + 0.01)),
                       "field 'x' disagrees"),
    "corrupt": ("bubble", _corrupt, "unreadable or corrupt .pt file"),
    "not_a_dict": ("gelslim", lambda p, r: torch.save(torch.zeros(3), p),
                   "expected a dict of tensors"),
}


@pytest.mark.parametrize("kind", sorted(BAD_FILES))
def test_bad_file_fails_with_file_and_field(tmp_path, kind):
  raw, written = small_tree(tmp_path)
  sensor, breaks, message = BAD_FILES[kind]
  bubble_path, gelslim_path = paths(raw)
  bad_path = bubble_path if sensor == "bubble" else gelslim_path
  breaks(bad_path, written[(layout.TRAIN, BAD_TOOL, BAD_GRASP)][sensor == "gelslim"])
  data_dir = tmp_path / "tfds"
  with pytest.raises(records.RecordError) as e:
    build(raw, str(data_dir), spec=TINY_SPEC)
  assert bad_path in str(e.value) and message in str(e.value)
  if kind == "pose_disagrees":  # Both files of the pair are named.
    assert bubble_path in str(e.value)
  assert not leftovers(data_dir), leftovers(data_dir)


def test_count_mismatch_names_tool_and_counts(tmp_path):
  raw, _ = small_tree(tmp_path)
  os.remove(paths(raw)[1])
  with pytest.raises(layout.LayoutError,
                     match=rf"tool '{BAD_TOOL}' \(train\): 6 Bubble file\(s\) in .* but 5 GelSlim"):
    build(raw, str(tmp_path / "tfds"), spec=TINY_SPEC)
  assert not leftovers(tmp_path / "tfds")


def test_bad_manual_dirs_are_named(tmp_path):
  missing = tmp_path / "missing"
  with pytest.raises(layout.LayoutError, match=f"{missing} does not exist"):
    build(str(missing), str(tmp_path / "tfds"))
  empty = tmp_path / "empty"
  empty.mkdir()
  with pytest.raises(layout.LayoutError, match=f"{empty} is empty"):
    build(str(empty), str(tmp_path / "tfds"))
  (empty / "notes.txt").write_text("not data")
  with pytest.raises(layout.LayoutError, match=f"{empty}: no tool folders found; expected "
                                               f"{empty}/train/bubbles/data/"):
    build(str(empty), str(tmp_path / "tfds"))
  assert not leftovers(tmp_path / "tfds")
  with pytest.raises(SystemExit, match=f"{missing} does not exist"):
    cli.main(["build", "touch2touch", "--manual-dir", str(missing), "--data-dir",
              str(tmp_path / "cli")])
  assert not os.path.exists(tmp_path / "cli")  # Nothing created for a bad manual dir.


def test_skip_bad_writes_the_rest_and_reports_every_file(tmp_path):
  raw, written = small_tree(tmp_path)
  b1, g1 = paths(raw, grasp=1)
  _corrupt(b1, None)
  b2, g2 = paths(raw, grasp=2)
  BAD_FILES["pose_disagrees"][1](g2, written[(layout.TRAIN, BAD_TOOL, 2)][1])
  b4, g4 = paths(raw, grasp=4)
  BAD_FILES["nan"][1](b4, written[(layout.TRAIN, BAD_TOOL, 4)][0])
  b5, g5 = paths(raw, grasp=5)
  BAD_FILES["fractional"][1](g5, written[(layout.TRAIN, BAD_TOOL, 5)][1])
  unpaired = paths(raw, tool="pattern_36", grasp=0)
  os.remove(unpaired[1])  # pattern_36 now has 2 Bubble files but 1 GelSlim file.
  misnamed = os.path.join(raw, "test", "test_only", "bubbles", "oops.pt")
  os.makedirs(os.path.dirname(misnamed))
  shutil.copy(paths(raw, grasp=0)[0], misnamed)

  with pytest.raises(layout.LayoutError):  # Fail-fast is the default.
    build(raw, str(tmp_path / "strict"), spec=TINY_SPEC)
  builder = build(raw, str(tmp_path / "tfds"), spec=TINY_SPEC, skip_bad=True)
  report = json.load(open(os.path.join(builder.data_path, builder_lib.SKIP_REPORT)))
  reasons = {s["file"]: s["reason"] for s in report["skipped"]}
  assert set(reasons) == {b1, g1, b2, g2, b4, g4, b5, g5, misnamed, paths(raw, "pattern_36", 0)[0],
                          paths(raw, "pattern_36", 1)[0], paths(raw, "pattern_36", 1)[1]}
  assert report["num_skipped_files"] == len(reasons) == builder.info.metadata["num_skipped_files"]
  assert "unreadable or corrupt" in reasons[b1] and b1 in reasons[g1]
  assert "field 'x' disagrees" in reasons[b2] == reasons[g2]
  assert "field 'bubble_depth_ref' has 1 NaN/inf" in reasons[b4] and b4 in reasons[g4]
  assert "field 'gelslim_ref' has 1 non-integer value(s)" in reasons[g5] and g5 in reasons[b5]
  assert "2 Bubble file(s)" in reasons[paths(raw, "pattern_36", 1)[1]]
  assert "does not match <tool>_data_<idx>.pt" in reasons[misnamed]
  assert not [f for f in os.listdir(builder.data_path) if f.startswith(".tmp")]

  # The good grasps keep the splits they have without the bad files.
  ds = dataset_lib.open_dataset(os.fspath(builder.data_path))
  assignment = splits_lib.assign_splits({BAD_TOOL: range(6)}, [BAD_TOOL], layout.UNSEEN_TOOLS)
  want = {split: sorted((t, f, g) for t, g in grasps if g not in (1, 2, 4, 5)
                        for f in records.FINGER_NAMES)
          for split, grasps in assignment.items()}
  assert set(ds.splits) == {s for s, items in want.items() if items}  # Empty ones left out.
  for split in ds.splits:
    source = ds.source(split)
    got = sorted((ds.tool_names[int(source[i]["tool"])], records.FINGER_NAMES[source[i]["finger"]],
                  int(source[i]["grasp_id"])) for i in range(len(source)))
    assert got == want[split]


# docs/paper_settings.md §1, written out again here as the reference.
PUBLISHED = {"bubble_mean": [0.0048], "bubble_std": [0.0047],
             "gelslim_mean": [-0.0107, -0.0063, -0.0087], "gelslim_std": [0.0687, 0.0428, 0.0576]}


def _names(key):
  return [key] if len(PUBLISHED[key]) == 1 else [f"{key}[{c}]" for c in range(3)]


def test_published_statistics_comparison_names_each_one_off_by_more_than_10_percent():
  stats = {k: list(v) if len(v) > 1 else v[0] for k, v in PUBLISHED.items()}
  assert norm_stats.differences_from_published(stats) == []
  stats["bubble_std"] = 0.0047 * 1.2  # 20% off.
  stats["bubble_mean"] = 0.0048 * 1.09  # 9%: within the tolerance.
  stats["gelslim_mean"] = [-0.0107, -0.0063 * 0.85, -0.0087]  # 15% off.
  stats["gelslim_std"] = [0.0687, 0.0428, -0.0576]
  lines = norm_stats.differences_from_published(stats)
  assert [line.split(" = ")[0] for line in lines] == [
      "bubble_std", "gelslim_mean[1] (G)", "gelslim_std[2] (B)"]
  assert "20% off" in lines[0] and "published 0.0047" in lines[0]


def test_build_warns_where_statistics_differ_from_published(tmp_path):
  """One warning (a DataWarning, `cttp-data: warning: ...` from the command) naming each
  statistic more than 10 % off; none where the comparison is off (simulated files)."""
  raw, _ = small_tree(tmp_path)
  with pytest.warns(data_warnings.DataWarning, match="normalisation statistics unlike") as record:
    builder = build(raw, str(tmp_path / "tfds"), spec=TINY_SPEC)
  with open(os.path.join(builder.data_path, stats_lib.STATS_FILE)) as f:
    stats = json.load(f)
  expected = set()
  for key, published in PUBLISHED.items():
    ours = np.atleast_1d(stats[key])
    for name, value, reference in zip(_names(key), ours, published):
      if abs(value - reference) > 0.1 * abs(reference):
        expected.add(name)
  [text] = [str(w.message) for w in record if "normalisation" in str(w.message)]
  warned = {name for key in PUBLISHED for name in _names(key) if f"{name} " in text}
  assert expected and warned == expected, text
  assert text.startswith(f"{builder.data_path}: ")
  with warnings.catch_warnings(record=True) as quiet:
    warnings.simplefilter("always")
    build(raw, str(tmp_path / "simulated"), spec=TINY_SPEC, compare_published=False)
  assert not [w for w in quiet if "normalisation" in str(w.message)]


def test_unknown_tools_are_seen_and_need_their_label(tmp_path):
  raw, _ = small_tree(tmp_path)
  for sensor in layout.SENSOR_FOLDERS:  # Rename pattern_32's folders to a tool the real list (docs/paper_settings.md §1) lacks.
    os.rename(layout.sensor_dir(raw, sensor, BAD_TOOL), layout.sensor_dir(raw, sensor, "peg_99"))
  with pytest.raises(layout.LayoutError, match="peg_99 are not in this builder's tool names"):
    build(raw, str(tmp_path / "tfds"), spec=TINY_SPEC)
  names = layout.tool_names(["peg_99", "pattern_36"])
  assert names == list(layout.KNOWN_TOOLS) + ["peg_99"]
  builder = build(raw, str(tmp_path / "tfds"), spec=TINY_SPEC, tool_names=names)
  ds = dataset_lib.open_dataset(os.fspath(builder.data_path))
  assert ds.tool_names[-1] == "peg_99" and "peg_99" in ds.metadata["seen_tools"]
  source = ds.source("train")
  assert {ds.tool_names[int(source[i]["tool"])] for i in range(len(source))} == {"peg_99"}
