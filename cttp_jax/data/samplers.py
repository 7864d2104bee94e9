"""Which pairs share a batch: the order of a training epoch, as a pure function.

    order = samplers.epoch_order(labels, batch_size, sampler, seed, epoch)

`config.data.sampler.name` picks one (cttp_jax/configs/common.py):
  * "random": what the pipeline always did (grain's seeded shuffle); no order here.
  * "pose_grouped": conditional negatives (Tsai et al. 2021, arXiv 2106.02866).
    Pairs are binned by pose (finger, and theta / y / z in bins of
    `bin_theta_deg`, `bin_y_mm`, `bin_z_mm`); each bin's pairs are dealt at
    random into groups of up to `group_size`, and batches are filled with whole
    groups, so a pair's negatives include other touches at the same pose: the
    edge's pose cannot tell them apart, the tool's pattern must. The sampler is
    tool-blind: it reads the pose, the finger and nothing else (`LABELS`), so
    no tool label reaches pretraining. On the simulator's grid of commanded
    poses a bin holds at most one pair per tool, so every group is of different
    tools anyway. A share `mix` of the pairs is left out of the grouping and
    fills ordinary random batches, so pose is still learnt. With `batch_block`
    B > 0 the batches are made at B and each global batch is N/B of them in a
    row (with config.loss.negative_block = B, each anchor then sees batch B's
    negatives exactly: the negatives ablation's share of same-pose negatives).
  * "one_finger": batches of one finger only, shuffled across fingers.
  * "authors": the authors' six loaders run in turn (MMintLab/CTTP training.py):
    one per finger and per interleaved third of the grasps (`num_angles_skip: 3`,
    the grasp's index mod 3, docs/data.md), each shuffled with its last partial
    batch dropped, the right finger's three first, then the left finger's.
The order is a deterministic function of (labels, seed, epoch): a resumed run
recomputes it, and grain's checkpointed position in the index stream restores
exactly where it stood. Within an epoch every pair appears at most once, except
that OrderedEpochs completes a pose_grouped epoch that packs a batch short with
its own first batches; an epoch holds whole global batches only.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from typing import Mapping

import grain
import numpy as np

SAMPLERS = ("random", "pose_grouped", "one_finger", "authors")
# The only labels a sampler may read: no sampler sees the tool (tests/cttp_jax/data/test_samplers.py).
LABELS = ("finger", "pose", "grasp_id")
AUTHORS_SUBSETS = 3  # The authors' num_angles_skip (data_prep/splits.py NUM_SUBSETS).
BIN_KEYS = ("bin_y_mm", "bin_z_mm", "bin_theta_deg")  # In the order of data_prep/pose.py POSE_FIELDS.


class SamplerError(ValueError):
  """The sampler's settings, or the data it is asked to group, cannot work."""


@dataclasses.dataclass(frozen=True)
class SamplerConfig:
  name: str = "random"
  group_size: int = 8
  mix: float = 0.0
  bin_y_mm: float = 1.0
  bin_z_mm: float = 1.0
  bin_theta_deg: float = 1.0
  batch_block: int = 0  # pose_grouped: batches made at this size, N / block to a batch (0: N).

  @classmethod
  def from_config(cls, c: Mapping | None) -> "SamplerConfig":
    """From config.data.sampler (a dict or ConfigDict; absent: random)."""
    if not c:
      return cls()
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(c) - fields)
    if unknown:
      raise SamplerError(f"config.data.sampler has unknown keys {unknown}; known: {sorted(fields)}")
    out = cls(**{k: c[k] for k in c})
    out.check()
    return out

  def check(self) -> None:
    if self.name not in SAMPLERS:
      raise SamplerError(f"config.data.sampler.name must be one of {SAMPLERS}, got {self.name!r}")
    if isinstance(self.group_size, bool) or not isinstance(self.group_size, int) or \
        self.group_size < 2:
      raise SamplerError(f"config.data.sampler.group_size must be an integer >= 2, got "
                         f"{self.group_size!r}")
    if not 0.0 <= float(self.mix) < 1.0:
      raise SamplerError(f"config.data.sampler.mix must be in [0, 1), got {self.mix!r}")
    for key in BIN_KEYS:
      if not float(getattr(self, key)) > 0:
        raise SamplerError(f"config.data.sampler.{key} must be > 0, got {getattr(self, key)!r}")
    if isinstance(self.batch_block, bool) or not isinstance(self.batch_block, int) or \
        self.batch_block < 0:
      raise SamplerError(f"config.data.sampler.batch_block must be an integer >= 0 (0: the "
                         f"whole batch), got {self.batch_block!r}")
    if self.batch_block and self.name != "pose_grouped":
      raise SamplerError(f"config.data.sampler.batch_block is {self.batch_block}, but only the "
                         f"pose_grouped sampler builds its batches from blocks (this is "
                         f"{self.name!r}); leave it 0")

  def block_size(self, batch_size: int) -> int:
    """The size the batches are made at: batch_block, or the batch when 0; raises
    SamplerError unless it divides `batch_size`."""
    if self.batch_block and batch_size % self.batch_block:
      raise SamplerError(f"config.data.sampler.batch_block is {self.batch_block}, which does not "
                         f"divide the global batch of {batch_size} pairs")
    return self.batch_block or batch_size


def pose_bins(labels: Mapping[str, np.ndarray], sampler: SamplerConfig) -> np.ndarray:
  """[N] integer bin of each pair: its finger and its pose rounded to the bins."""
  widths = np.asarray([getattr(sampler, k) for k in BIN_KEYS], np.float64)
  cells = np.floor(np.asarray(labels["pose"], np.float64) / widths + 0.5).astype(np.int64)
  keys = np.concatenate([np.asarray(labels["finger"], np.int64)[:, None], cells], axis=1)
  return np.unique(keys, axis=0, return_inverse=True)[1].reshape(-1)


def _deal_groups(members: np.ndarray, size: int, rng: np.random.Generator
                 ) -> list[np.ndarray]:
  """One bin's pairs dealt at random into groups of up to `size`; a last pair left
  alone comes back as a one-pair group. Tool-blind: only the pairs' indices."""
  alive = [int(i) for i in rng.permutation(members)]
  groups = []
  while len(alive) >= 2:
    chosen = [alive[i] for i in rng.permutation(len(alive))[:size]]
    groups.append(np.asarray(chosen))
    taken = set(chosen)
    alive = [i for i in alive if i not in taken]
  return groups + [np.asarray([i]) for i in alive]


def _fill_batches(groups: list[np.ndarray], batch_size: int) -> list[np.ndarray]:
  """Whole groups packed into batches in the given order; a group that does not fit
  starts the next batch, and the singles (one-pair groups) fill the gaps."""
  singles = [g for g in groups if len(g) == 1]
  multi = [g for g in groups if len(g) > 1]
  batches, current, filled = [], [], 0
  for group in multi:
    if filled + len(group) > batch_size:
      while filled < batch_size and singles:
        current.append(singles.pop())
        filled += 1
      if filled == batch_size:
        batches.append(np.concatenate(current))
      else:  # Not enough singles left to fill it: its pairs join the singles.
        singles += [np.asarray([i]) for g in current for i in g]
      current, filled = [], 0
    current.append(group)
    filled += len(group)
  rest = current + singles  # The last groups and every single left: cut into batches.
  flat = np.concatenate(rest) if rest else np.zeros(0, np.int64)
  for start in range(0, len(flat) - batch_size + 1, batch_size):
    batches.append(flat[start:start + batch_size])
  return [b for b in batches if len(b) == batch_size]


def _authors_loaders(labels: Mapping[str, np.ndarray]) -> list[np.ndarray]:
  """The pairs of each of the authors' loaders, in their order: (finger 0, third 0),
  (finger 0, third 1), ..., (finger 1, third 2), a third being grasp index mod 3."""
  fingers = np.asarray(labels["finger"])
  thirds = np.asarray(labels["grasp_id"]) % AUTHORS_SUBSETS
  return [np.flatnonzero((fingers == f) & (thirds == t))
          for f in np.unique(fingers) for t in range(AUTHORS_SUBSETS)]


def _whole_batches(members: np.ndarray, batch_size: int) -> list[np.ndarray]:
  usable = len(members) - len(members) % batch_size
  return list(members[:usable].reshape(-1, batch_size))


def epoch_order(labels: Mapping[str, np.ndarray], batch_size: int, sampler: SamplerConfig,
                seed: int, epoch: int) -> np.ndarray:
  """The indices of one epoch, in batch order (a multiple of `batch_size` long).
  `labels` holds at least the fields the sampler reads (`LABELS`), never the tool."""
  n = len(labels["finger"])
  rng = np.random.default_rng([seed, epoch, 0x5A3F])
  if sampler.name == "authors":  # The loaders run in turn: no shuffle across them.
    batches = [b for members in _authors_loaders(labels)
               for b in _whole_batches(rng.permutation(members), batch_size)]
    if not batches:
      raise SamplerError(f"the authors sampler makes no whole batch of {batch_size} from {n} pairs")
    return np.concatenate(batches)
  if sampler.name == "one_finger":
    fingers = np.asarray(labels["finger"])
    batches = []
    for finger in np.unique(fingers):
      batches += _whole_batches(rng.permutation(np.flatnonzero(fingers == finger)), batch_size)
  elif sampler.name == "pose_grouped":
    block = sampler.block_size(batch_size)
    order = rng.permutation(n)
    num_mixed = int(round(sampler.mix * n))
    mixed, grouped = order[:num_mixed], order[num_mixed:]
    bins = pose_bins(labels, sampler)
    groups = []
    for b in np.unique(bins[grouped]):
      groups += _deal_groups(grouped[bins[grouped] == b], sampler.group_size, rng)
    groups = [groups[i] for i in rng.permutation(len(groups))]
    batches = _fill_batches(groups, block)
    batches += _whole_batches(mixed, block)
  else:
    raise SamplerError(f"epoch_order: sampler {sampler.name!r} has no order of its own")
  per_batch = batch_size // len(batches[0]) if batches else 1  # Blocks to a global batch.
  batches = [batches[i] for i in rng.permutation(len(batches))]
  batches = batches[:len(batches) - len(batches) % per_batch]
  if not batches:
    raise SamplerError(f"the {sampler.name} sampler makes no whole batch of {batch_size} "
                       f"from {n} pairs")
  return np.concatenate(batches)


def group_stats(labels: Mapping[str, np.ndarray], sampler: SamplerConfig) -> dict[str, float]:
  """How far a dataset can be grouped: pose bins, pairs per bin, and the share of
  pairs whose bin holds another pair (for the error before training)."""
  bins = pose_bins(labels, sampler)
  counts = np.bincount(bins)
  return {"bins": int(len(counts)), "pairs_per_bin": len(bins) / max(len(counts), 1),
          "groupable_share": float((counts[bins] >= 2).mean()) if len(bins) else 0.0,
          "max_pairs_per_bin": int(counts.max(initial=0))}


MIN_GROUPABLE_SHARE = 0.5  # Below it, most "grouped" batches would be random ones.


def _wider_bins(labels: Mapping[str, np.ndarray], sampler: SamplerConfig) -> str:
  """The hint for ungroupable poses: the smallest of 2x-32x the bins that groups enough
  pairs, or why no width helps (every pair alone in its finger)."""
  for factor in (2, 4, 8, 16, 32):
    wider = dataclasses.replace(sampler, **{k: getattr(sampler, k) * factor for k in BIN_KEYS})
    if group_stats(labels, wider)["groupable_share"] >= MIN_GROUPABLE_SHARE:
      return (f"bins {factor}x as wide would group {100 * group_stats(labels, wider)['groupable_share']:.0f}% "
              f"(config.data.sampler.bin_theta_deg={wider.bin_theta_deg:g}, "
              f"bin_y_mm={wider.bin_y_mm:g}, bin_z_mm={wider.bin_z_mm:g}); or use sampler 'random'")
  return "no bin up to 32x as wide groups enough pairs; use sampler 'random'"


def check_groupable(labels: Mapping[str, np.ndarray], sampler: SamplerConfig, batch_size: int,
                    where: str) -> None:
  """Raises SamplerError, naming the dataset `where` and the numbers, when the sampler
  cannot fill its batches from these labels."""
  n = len(labels.get("finger", ()))
  if sampler.name == "pose_grouped":
    if "pose" not in labels or np.asarray(labels["pose"]).ndim != 2:
      raise SamplerError(f"{where}: the pose_grouped sampler needs a pose label per pair "
                         "(field 'pose': y_mm, z_mm, theta_deg); this split has none")
    stats = group_stats(labels, sampler)
    if stats["groupable_share"] < MIN_GROUPABLE_SHARE:
      spread = np.ptp(np.asarray(labels["pose"], np.float64), axis=0) if n else np.zeros(3)
      raise SamplerError(
          f"{where}: the pose_grouped sampler found {stats['bins']} pose bins "
          f"(bins {sampler.bin_theta_deg:g} deg, {sampler.bin_y_mm:g} mm, {sampler.bin_z_mm:g} mm; "
          f"the poses span {spread[2]:.1f} deg, {spread[0]:.1f} mm, {spread[1]:.1f} mm) "
          f"holding {stats['pairs_per_bin']:.1f} pairs each; only "
          f"{100 * stats['groupable_share']:.0f}% of the {n} pairs share a bin with another "
          f"pair (at least {100 * MIN_GROUPABLE_SHARE:.0f}% needed): {_wider_bins(labels, sampler)}")
  if sampler.name in ("one_finger", "authors"):
    loaders = (_authors_loaders(labels) if sampler.name == "authors" else
               [np.flatnonzero(np.asarray(labels["finger"]) == f)
                for f in np.unique(np.asarray(labels["finger"]))])
    sizes = [len(m) for m in loaders]
    if max(sizes, default=0) < batch_size:
      what = ("one finger and one third of the grasps (grasp index mod 3)"
              if sampler.name == "authors" else "one finger")
      raise SamplerError(f"{where}: the {sampler.name} sampler needs a batch of {batch_size} "
                         f"pairs of {what}; its loaders have {sizes} pairs")


class OrderedEpochs(grain.MapDataset):
  """A MapDataset over `parent` whose epoch e is epoch_order(..., e), repeated forever.

  Random access by global index (epoch * epoch_length + position), so grain's
  iterator state (its position) checkpoints and restores it exactly.
  """

  def __init__(self, parent: grain.MapDataset, labels: Mapping[str, np.ndarray],
               batch_size: int, sampler: SamplerConfig, seed: int):
    super().__init__(parent)
    self._labels = {k: np.asarray(v) for k, v in labels.items()}
    self._batch_size, self._sampler, self._seed = batch_size, sampler, seed
    # pose_grouped's epochs can differ by a batch or two (how the groups pack): every
    # epoch is held to the first's length, a longer one cut, a shorter one completed
    # with its own first batches.
    self._epoch_length = len(epoch_order(self._labels, batch_size, sampler, seed, 0))

  @functools.lru_cache(maxsize=2)
  def _order(self, epoch: int) -> np.ndarray:
    order = epoch_order(self._labels, self._batch_size, self._sampler, self._seed, epoch)
    if len(order) < self._epoch_length:
      order = np.concatenate([order, order[:self._epoch_length - len(order)]])
    return order[:self._epoch_length]

  @property
  def epoch_length(self) -> int:
    return self._epoch_length

  def __len__(self) -> int:
    return sys.maxsize

  def __getitem__(self, index):
    if isinstance(index, slice):
      return self.slice(index)
    epoch, position = divmod(int(index), self._epoch_length)
    return self._parent[int(self._order(epoch)[position])]

  def __str__(self) -> str:
    return f"OrderedEpochs({self._sampler.name})"
