"""No grasp in two splits: both builders' datasets, read back, without data_prep/splits.py.

Each dataset is built and every split read back. A grasp is (tool, grasp_id):
its two fingers share the tool and the pose label, so a grasp with one finger
in train and the other in a test split is train/test leakage. The split sizes
are worked out here from the authors' recipe (docs/paper_settings.md §1):
concatenate the tools' grasps in the authors' tool order, take every 3rd from
offsets 0, 1, 2, and cut each subset at floor(0.8 n) (seen tools) and the held
out part, or the subset of unseen tools, at floor(0.5 m).
"""

from __future__ import annotations

import collections

import pytest

from cttp_jax.data import dataset as dataset_lib
from data_prep.simulator import presets

MAIN_SPLITS = ("train", "unseen_grasps_val", "unseen_grasps_test", "unseen_tools_val",
               "unseen_tools_test")
# The authors' config order (docs/paper_settings.md §1).
AUTHORS_SEEN = ("pattern_01_2_lines_angle_1", "pattern_02_2_lines_angle_2",
                "pattern_03_2_lines_angle_3", "pattern_04_3_lines_angle_1",
                "pattern_06_5_lines_angle_1", "pattern_31_rod", "pattern_32", "pattern_33",
                "pattern_37")
AUTHORS_UNSEEN = ("pattern_05_3_lines_angle_2", "pattern_35", "pattern_36")


def read_grasps(directory: str) -> dict[str, list[tuple[str, int, int]]]:
  """split -> [(tool, grasp_id, finger)] of every example, from the built files."""
  ds = dataset_lib.open_dataset(directory)
  out = {}
  for split in ds.splits:
    source = ds.source(split)
    out[split] = [(ds.tool_names[int(ex["tool"])], int(ex["grasp_id"]), int(ex["finger"]))
                  for ex in (source[i] for i in range(len(source)))]
  return out


def recipe_grasp_counts(grasps_per_tool: dict[str, int]) -> dict[str, dict[int, int]]:
  """split -> {subset offset: number of grasps}, by the recipe's arithmetic."""
  seen = sum(grasps_per_tool.get(t, 0) for t in AUTHORS_SEEN)
  unseen = sum(grasps_per_tool.get(t, 0) for t in AUTHORS_UNSEEN)
  out = collections.defaultdict(dict)
  for offset in range(3):
    n = len(range(offset, seen, 3))
    train = 4 * n // 5  # floor(0.8 n), exactly.
    val = (n - train) // 2
    out["train"][offset] = train
    out["unseen_grasps_val"][offset] = val
    out["unseen_grasps_test"][offset] = n - train - val
    m = len(range(offset, unseen, 3))
    out["unseen_tools_val"][offset] = m // 2
    out["unseen_tools_test"][offset] = m - m // 2
  return out


def check_no_leakage(by_split: dict, grasps_per_tool: dict[str, int]) -> None:
  split_of = {}
  for split, items in by_split.items():
    fingers = collections.defaultdict(list)
    for tool, grasp, finger in items:
      fingers[(tool, grasp)].append(finger)
    for grasp, found in fingers.items():
      assert sorted(found) == [0, 1], f"{grasp} has fingers {found} in {split}"
      assert grasp not in split_of, f"{grasp} is in {split_of.get(grasp)} and {split}"
      split_of[grasp] = split
  # Every grasp is somewhere; the unseen tools only in unseen_tools_*.
  assert set(split_of) == {(t, g) for t, n in grasps_per_tool.items() for g in range(n)}
  for (tool, _), split in split_of.items():
    assert split.startswith("unseen_tools") == (tool in AUTHORS_UNSEEN), (tool, split)
  # Sizes per subset: a grasp's subset is its position in the concatenation mod 3.
  position = {}
  for tools in (AUTHORS_SEEN, AUTHORS_UNSEEN):
    order = [(t, g) for t in tools for g in range(grasps_per_tool.get(t, 0))]
    position.update({grasp: i for i, grasp in enumerate(order)})
  want = recipe_grasp_counts(grasps_per_tool)
  for split in MAIN_SPLITS:
    got = collections.Counter(position[g] % 3 for g, s in split_of.items() if s == split)
    assert {k: got.get(k, 0) for k in range(3)} == want[split], split


def test_synthetic_tiny_has_no_grasp_in_two_splits(tiny_dataset_dir):
  tiny = presets.get_preset("tiny")
  by_split = read_grasps(tiny_dataset_dir)
  assert set(by_split) == set(MAIN_SPLITS)
  grasps_per_tool = {t: tiny.num_grasps for t in AUTHORS_SEEN + AUTHORS_UNSEEN}
  check_no_leakage(by_split, grasps_per_tool)
  # 378 seen grasps: subsets of 126 -> 100 train, 13 val, 13 test each.
  assert len(by_split["unseen_grasps_test"]) == 2 * 3 * 13


def test_touch2touch_has_no_grasp_in_two_splits(tmp_path):
  pytest.importorskip("torch")
  from data_prep import touch2touch_layout as layout  # pylint: disable=g-import-not-at-top
  from tests.data_prep.builders import test_touch2touch as t2t  # pylint: disable=g-import-not-at-top
  # Uneven tool sizes, not multiples of 3, so that subsets of the concatenation
  # differ from subsets taken per tool.
  grasps_per_tool = {"pattern_01_2_lines_angle_1": 13, "pattern_32": 8, "pattern_37": 10,
                     "pattern_05_3_lines_angle_2": 5, "pattern_35": 7}
  raw = str(tmp_path / "raw")
  t2t.write_tree(raw, t2t.TINY, [(layout.TRAIN, t, n) for t, n in grasps_per_tool.items()],
                 gelslim_dtype="uint8")
  builder = t2t.build(raw, str(tmp_path / "tfds"), spec=t2t.TINY_SPEC)
  by_split = read_grasps(str(builder.data_path))
  assert set(by_split) == set(MAIN_SPLITS)
  check_no_leakage(by_split, grasps_per_tool)
  # 31 seen grasps: subsets of 11, 10, 10 -> 8 train each; 3, 2, 2 held out.
  assert len(by_split["unseen_grasps_test"]) == 2 * (2 + 1 + 1)
