"""The authors' split recipe (docs/paper_settings.md §1), shared by both builders.

Seen tools, for each tool and finger separately: take every 3rd grasp in
sorted order (3 interleaved subsets), split each subset 80/20 at random with a
fixed seed, and split the 20% (unseen grasps) 50/50 into val and test.
Unseen tools: each tool and finger's grasps are split 50/50 into val and test.
"""

from __future__ import annotations

import zlib
from typing import Mapping, Sequence

import numpy as np

SPLITS = ("train", "unseen_grasps_val", "unseen_grasps_test", "unseen_tools_val",
          "unseen_tools_test")
NUM_SUBSETS = 3


def _rng(seed: int, *names) -> np.random.Generator:
  # A stable hash (not Python's salted hash) so splits are reproducible.
  keys = [zlib.crc32(str(n).encode()) for n in names]
  return np.random.default_rng([seed, *keys])


def _split_unseen_grasps(grasps: Sequence[int], rng_key) -> dict[str, list[int]]:
  out = {"train": [], "unseen_grasps_val": [], "unseen_grasps_test": []}
  for subset_index in range(NUM_SUBSETS):
    subset = list(grasps[subset_index::NUM_SUBSETS])
    order = _rng(*rng_key, subset_index).permutation(len(subset))
    subset = [subset[i] for i in order]
    num_train = int(round(0.8 * len(subset)))
    held_out = subset[num_train:]
    num_val = len(held_out) // 2
    out["train"] += subset[:num_train]
    out["unseen_grasps_val"] += held_out[:num_val]
    out["unseen_grasps_test"] += held_out[num_val:]
  return out


def _split_unseen_tool(grasps: Sequence[int], rng_key) -> dict[str, list[int]]:
  order = _rng(*rng_key).permutation(len(grasps))
  shuffled = [grasps[i] for i in order]
  half = len(shuffled) // 2
  return {"unseen_tools_val": shuffled[:half], "unseen_tools_test": shuffled[half:]}


def assign_splits(grasps_by_tool: Mapping[str, Sequence[int]], fingers: Sequence[str],
                  unseen_tools: Sequence[str], seed: int = 42
                  ) -> dict[str, list[tuple[str, str, int]]]:
  """Returns split -> sorted [(tool, finger, grasp_id)] covering every grasp once."""
  out = {name: [] for name in SPLITS}
  for tool, grasp_ids in grasps_by_tool.items():
    grasps = sorted(grasp_ids)
    for finger in fingers:
      key = (seed, tool, finger)
      parts = (_split_unseen_tool(grasps, key) if tool in unseen_tools
               else _split_unseen_grasps(grasps, key))
      for split, ids in parts.items():
        out[split] += [(tool, finger, g) for g in ids]
  return {split: sorted(items) for split, items in out.items()}
