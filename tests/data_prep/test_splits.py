"""data_prep/splits.py against the authors' procedure run with torch's own random_split.

The reference below follows their `get_tactile_datasets` (MMintLab/CTTP,
joint_embedding_learning/data/datasets.py) step by step, with plain lists in
place of their datasets: per finger, the concatenated files of the tools,
every 3rd from offsets 0, 1, 2, `random_split` into `int(0.8 n)` and the rest,
then the rest into `int(0.5 m)` and the rest; each call with a generator
seeded 0.
"""

from __future__ import annotations

import pytest

from data_prep import splits as splits_lib
from data_prep.simulator import tools as tools_lib

torch = pytest.importorskip("torch")


def authors_splits(seen: list, unseen: list) -> dict[str, set]:
  """seen, unseen: the concatenated [(tool, grasp_id)] of each tool list."""
  def split(items, fraction):
    first = int(fraction * len(items))
    return torch.utils.data.random_split(items, [first, len(items) - first],
                                         generator=torch.Generator().manual_seed(0))
  out = {name: set() for name in splits_lib.SPLITS}
  for start in range(3):
    train, held_out = split(seen[start::3], 0.8)
    val, test = split(held_out, 0.5)
    out["train"] |= set(train)
    out["unseen_grasps_val"] |= set(val)
    out["unseen_grasps_test"] |= set(test)
    val, test = split(unseen[start::3], 0.5)
    out["unseen_tools_val"] |= set(val)
    out["unseen_tools_test"] |= set(test)
  return out


CASES = {
    "real_size": {t: range(1344) for t in tools_lib.TOOL_NAMES},
    "uneven": {"pattern_01_2_lines_angle_1": range(13), "pattern_32": range(8),
               "pattern_37": range(10), "pattern_35": range(7),
               "pattern_05_3_lines_angle_2": range(5)},
    "gaps": {"pattern_31_rod": [0, 2, 3, 7, 9, 10, 11, 20], "pattern_33": range(5),
             "pattern_36": [1, 4, 5, 6]},
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.filterwarnings("ignore:Length of split")
def test_same_grasps_as_the_authors_random_split(case):
  grasps = CASES[case]
  seen = [(t, g) for t in tools_lib.SEEN_TOOLS if t in grasps for g in grasps[t]]
  unseen = [(t, g) for t in tools_lib.UNSEEN_TOOLS if t in grasps for g in grasps[t]]
  want = authors_splits(seen, unseen)
  got = splits_lib.assign_splits(grasps, tools_lib.SEEN_TOOLS, tools_lib.UNSEEN_TOOLS,
                                 backend="torch")
  for split in splits_lib.SPLITS:
    assert set(got[split]) == want[split], split
    assert len(got[split]) == len(want[split])


def test_real_sizes():
  """The sizes of docs/paper_settings.md §1's data: 4032 grasps per seen subset
  -> 3225 train, 807 held out -> 403 val, 404 test; 1344 per unseen subset."""
  got = splits_lib.assign_splits(CASES["real_size"], tools_lib.SEEN_TOOLS,
                                 tools_lib.UNSEEN_TOOLS, backend="torch")
  assert {s: len(v) for s, v in got.items()} == {
      "train": 3 * 3225, "unseen_grasps_val": 3 * 403, "unseen_grasps_test": 3 * 404,
      "unseen_tools_val": 3 * 672, "unseen_tools_test": 3 * 672}


def test_numpy_fallback_has_the_structure_not_the_indices():
  grasps = CASES["uneven"]
  by_torch = splits_lib.assign_splits(grasps, tools_lib.SEEN_TOOLS, tools_lib.UNSEEN_TOOLS,
                                      backend="torch")
  by_numpy = splits_lib.assign_splits(grasps, tools_lib.SEEN_TOOLS, tools_lib.UNSEEN_TOOLS,
                                      backend="numpy")
  assert {s: len(v) for s, v in by_numpy.items()} == {s: len(v) for s, v in by_torch.items()}
  assert by_numpy != by_torch
  assert by_numpy == splits_lib.assign_splits(grasps, tools_lib.SEEN_TOOLS,
                                              tools_lib.UNSEEN_TOOLS, backend="numpy")
  everything = sorted((t, g) for t, ids in grasps.items() for g in ids)
  assert sorted(g for items in by_numpy.values() for g in items) == everything


def test_bad_tool_lists_are_named():
  with pytest.raises(ValueError, match="peg_99 are neither seen nor unseen"):
    splits_lib.assign_splits({"peg_99": range(3)}, tools_lib.SEEN_TOOLS, tools_lib.UNSEEN_TOOLS)
  with pytest.raises(ValueError, match="pattern_35 are listed as both"):
    splits_lib.assign_splits({}, ["pattern_35"], ["pattern_35"])
  with pytest.raises(ValueError, match="Unknown split backend 'jax'"):
    splits_lib.permutation(3, 0, "jax")
