"""The authors' split recipe (docs/paper_settings.md §1), shared by both builders.

As in their `joint_embedding_learning/data/datasets.py` (MMintLab/CTTP):

- Seen tools: concatenate all seen tools' grasps (tool order as given, each
  tool's grasps in natural order), take every 3rd grasp from offsets 0, 1 and 2
  (3 interleaved subsets), split each subset into `int(0.8 * n)` train grasps
  and the rest, and split the rest into `int(0.5 * m)` val and the rest test.
- Unseen tools: the same interleaved subsets of their concatenated grasps, each
  split `int(0.5 * n)` val and the rest test.
- Every split draws one permutation, `randperm(n)` from a generator seeded 0,
  and cuts it into consecutive lengths, as `torch.utils.data.random_split`
  does. The permutation is over grasps, shared by both fingers, so a grasp's
  two fingers always share a split.

With torch installed the permutation is torch's own, so a build of the real
files has the authors' very grasps in each split. Without torch it is numpy's:
the same sizes and structure, but not the same grasps (the builders record
which one was used in the dataset's metadata, `split_permutation`).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

SPLITS = ("train", "unseen_grasps_val", "unseen_grasps_test", "unseen_tools_val",
          "unseen_tools_test")
NUM_SUBSETS = 3  # The authors' `num_angles_skip`.
SEED = 0
TRAIN_FRACTION = 0.8
VAL_FRACTION = 0.5
BACKENDS = ("torch", "numpy")

Grasp = tuple[str, int]  # (tool, grasp_id)


def default_backend() -> str:
  """"torch" where torch is installed (index-identical to the authors), else "numpy"."""
  try:
    import torch  # pylint: disable=g-import-not-at-top,unused-import
  except ImportError:
    return "numpy"
  return "torch"


def permutation(n: int, seed: int, backend: str) -> list[int]:
  """A random order of range(n): torch.randperm with a generator seeded `seed`
  (what random_split draws), or numpy's equivalent."""
  if backend == "torch":
    import torch  # pylint: disable=g-import-not-at-top
    return torch.randperm(n, generator=torch.Generator().manual_seed(seed)).tolist()
  if backend == "numpy":
    return np.random.default_rng(seed).permutation(n).tolist()
  raise ValueError(f"Unknown split backend {backend!r}; expected one of {', '.join(BACKENDS)}")


def split_lengths(n: int, fraction: float) -> list[int]:
  """[int(fraction * n), rest]: how the authors size their splits. (random_split
  given fractions would floor each and hand out the remainder from the first,
  which differs for some n.)"""
  first = int(fraction * n)
  return [first, n - first]


def random_split(items: Sequence, lengths: Sequence[int], seed: int, backend: str
                 ) -> list[list]:
  """`torch.utils.data.random_split(items, lengths, generator=...manual_seed(seed))`
  as lists: one permutation, cut into consecutive pieces."""
  if sum(lengths) != len(items):
    raise ValueError(f"split lengths {list(lengths)} do not add up to {len(items)} items")
  order = permutation(len(items), seed, backend)
  pieces, start = [], 0
  for length in lengths:
    pieces.append([items[i] for i in order[start:start + length]])
    start += length
  return pieces


def ordered_grasps(grasps_by_tool: Mapping[str, Sequence[int]], tools: Sequence[str]
                   ) -> list[Grasp]:
  """All grasps of `tools`, tool after tool, each tool's in natural order."""
  return [(tool, g) for tool in tools for g in sorted(grasps_by_tool.get(tool, ()))]


def _split_seen(grasps: Sequence[Grasp], seed: int, backend: str) -> dict[str, list[Grasp]]:
  out = {"train": [], "unseen_grasps_val": [], "unseen_grasps_test": []}
  for offset in range(NUM_SUBSETS):
    subset = list(grasps[offset::NUM_SUBSETS])
    train, held_out = random_split(subset, split_lengths(len(subset), TRAIN_FRACTION), seed,
                                   backend)
    val, test = random_split(held_out, split_lengths(len(held_out), VAL_FRACTION), seed,
                             backend)
    out["train"] += train
    out["unseen_grasps_val"] += val
    out["unseen_grasps_test"] += test
  return out


def _split_unseen(grasps: Sequence[Grasp], seed: int, backend: str) -> dict[str, list[Grasp]]:
  out = {"unseen_tools_val": [], "unseen_tools_test": []}
  for offset in range(NUM_SUBSETS):
    subset = list(grasps[offset::NUM_SUBSETS])
    val, test = random_split(subset, split_lengths(len(subset), VAL_FRACTION), seed, backend)
    out["unseen_tools_val"] += val
    out["unseen_tools_test"] += test
  return out


def _check_tools(grasps_by_tool, seen_tools, unseen_tools) -> None:
  unknown = sorted(set(grasps_by_tool) - set(seen_tools) - set(unseen_tools))
  if unknown:
    raise ValueError(f"tool(s) {', '.join(unknown)} are neither seen nor unseen tools")
  both = sorted(set(seen_tools) & set(unseen_tools))
  if both:
    raise ValueError(f"tool(s) {', '.join(both)} are listed as both seen and unseen")


def authors_order(grasps_by_tool: Mapping[str, Sequence[int]], seen_tools: Sequence[str],
                  unseen_tools: Sequence[str], seed: int = SEED, backend: str | None = None
                  ) -> dict[str, list[Grasp]]:
  """split -> its grasps in the order the authors' loaders read them: the three
  interleaved subsets in turn, each in its random_split order. Their ConcatDataset
  of a split is this list for the right finger, then again for the left
  (evaluation/evaluators/paper_probe.py); assign_splits sorts the same grasps."""
  _check_tools(grasps_by_tool, seen_tools, unseen_tools)
  backend = backend or default_backend()
  return {**_split_seen(ordered_grasps(grasps_by_tool, seen_tools), seed, backend),
          **_split_unseen(ordered_grasps(grasps_by_tool, unseen_tools), seed, backend)}


def assign_splits(grasps_by_tool: Mapping[str, Sequence[int]], seen_tools: Sequence[str],
                  unseen_tools: Sequence[str], seed: int = SEED, backend: str | None = None
                  ) -> dict[str, list[Grasp]]:
  """Returns split -> sorted [(tool, grasp_id)], covering every grasp once.

  `seen_tools` and `unseen_tools` give the tool order of the concatenation
  (the authors' config order); a tool with no grasps is simply absent.
  Each grasp stands for both its fingers.
  """
  out = authors_order(grasps_by_tool, seen_tools, unseen_tools, seed, backend)
  return {split: sorted(out[split]) for split in SPLITS}


def split_metadata(backend: str, seed: int = SEED) -> dict:
  """What a built dataset records about how its splits were drawn."""
  return {"splits": "grasp-level", "split_seed": seed, "split_permutation": backend}
