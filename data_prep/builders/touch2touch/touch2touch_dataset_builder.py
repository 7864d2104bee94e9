"""touch2touch: the MMint lab's paired GelSlim / Soft Bubble grasps, from their raw .pt files.

Build:                 cttp-data build touch2touch --manual-dir RAW --data-dir DIR
With the TFDS CLI:     tfds build data_prep/builders/touch2touch --manual_dir RAW --data_dir DIR
Needs torch to read the files: pip install -e .[touch2touch]
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import functools
import logging
import multiprocessing
import os
from typing import Callable, Iterable, Iterator, Sequence

import tensorflow_datasets as tfds
from tqdm import tqdm

from data_prep import records
from data_prep import schema
from data_prep import splits as splits_lib
from data_prep import touch2touch_layout as layout

SKIP_REPORT = "skipped_files.json"
EXTRA_SPLITS = {group: f"extra_{group}" for group in layout.EXTRA_GROUPS}


def default_workers() -> int:
  # The TFDS writer runs in the main process and caps the speed-up; each
  # worker also holds its own torch.
  return min(4, os.cpu_count() or 1)


class Builder(tfds.core.GeneratorBasedBuilder):
  """Real paired touches, one example per finger of each grasp."""

  VERSION = tfds.core.Version("1.0.0")
  RELEASE_NOTES = {
      "1.0.0": "Initial release: converter for the lab's raw .pt files, the authors' splits, "
               "optional test/{train_only,test_only} files as extra splits.",
  }
  MANUAL_DOWNLOAD_INSTRUCTIONS = """
  The Touch2Touch files are distributed by the MMint lab (https://www.mmintlab.com);
  they cannot be downloaded automatically. Put them in the manual directory as
    <manual_dir>/train/bubbles/data/bubble_style_transfer_dataset_bubbles_<tool>/data_<i>.pt
    <manual_dir>/train/gelslims/data/gelslim_style_transfer_dataset_gelslim_<tool>/data_<i>.pt
  and optionally
    <manual_dir>/test/{train_only,test_only}/{bubbles,gelslims}/<tool>_data_<idx>.pt
  then run: cttp-data build touch2touch --manual-dir <manual_dir> --data-dir <data_dir>
  """

  def __init__(self, *, tool_names: Sequence[str] | None = None, skip_bad: bool = False,
               num_workers: int | None = None, spec: records.RecordSpec | None = None,
               file_format=None, **kwargs):
    """`tool_names`: label names (default: the 12 of docs/paper_settings.md §1; the CLI adds any other
    tool folders it finds). `skip_bad`: leave out unusable files and list them
    in skipped_files.json instead of failing. `num_workers`: conversion
    processes (default: up to 4). `spec`: expected image sizes (default: the
    real sensors')."""
    self._tool_names = list(tool_names or layout.tool_names(()))
    self._skip_bad = skip_bad
    self._num_workers = num_workers if num_workers is not None else default_workers()
    self._spec = spec or records.RecordSpec()
    self._skipped: dict[str, layout.Skipped] = {}
    self._convert: Callable | None = None
    # array_record by default: the input pipeline needs random access.
    super().__init__(file_format=file_format or "array_record", **kwargs)

  def _info(self) -> tfds.core.DatasetInfo:
    return self.dataset_info_from_configs(
        features=schema.features(self._tool_names, self._spec.bubble_shape,
                                 self._spec.gelslim_shape),
        supervised_keys=None,
        homepage="https://www.mmintlab.com/research/cttp/",
        metadata=tfds.core.MetadataDict(
            source="touch2touch",
            seen_tools=[t for t in self._tool_names if t not in layout.UNSEEN_TOOLS],
            unseen_tools=[t for t in self._tool_names if t in layout.UNSEEN_TOOLS],
            bubble_shape=list(self._spec.bubble_shape),
            gelslim_shape=list(self._spec.gelslim_shape),
        ),
    )

  def _manual_dir(self, dl_manager) -> str:
    # TFDS's own check lumps "missing" and "empty" together; ours names which.
    path = getattr(dl_manager, "_manual_dir", None)
    return layout.check_manual_dir(os.fspath(path) if path else os.fspath(dl_manager.manual_dir))

  def _split_generators(self, dl_manager: tfds.download.DownloadManager):
    tree = layout.discover(self._manual_dir(dl_manager), skip_bad=self._skip_bad)
    unknown = sorted(set(tree.tools) - set(self._tool_names))
    if unknown:
      raise layout.LayoutError(
          f"{tree.root}: tool folder(s) {', '.join(unknown)} are not in this builder's tool "
          "names; pass tool_names=touch2touch_layout.tool_names(found) (the cttp-data CLI does)")
    for s in tree.skipped:
      self._skipped[s.path] = s
    pairs = {(p.group, p.tool, p.grasp_id): p for p in tree.pairs}

    train = tree.pairs_in(layout.TRAIN)
    grasps_by_tool = collections.defaultdict(list)
    for p in train:
      grasps_by_tool[p.tool].append(p.grasp_id)
    # Every grasp position takes part in the assignment, so skipping a bad file
    # later never moves another grasp to a different split.
    assignment = {split: [(layout.TRAIN, *item) for item in items]
                  for split, items in splits_lib.assign_splits(
                      grasps_by_tool, records.FINGER_NAMES, layout.UNSEEN_TOOLS).items()}
    for group, split in EXTRA_SPLITS.items():
      assignment[split] = [(group, p.tool, f, p.grasp_id) for p in tree.pairs_in(group)
                           for f in records.FINGER_NAMES]

    self.info.metadata.update(
        tools_found=tree.tools,
        grasps_per_tool={g: dict(collections.Counter(p.tool for p in tree.pairs_in(g)))
                         for g in layout.GROUPS},
        skip_bad=self._skip_bad)
    generators = {}
    for split, items in assignment.items():
      if items:
        generators[split] = self._generate_examples(split, items, pairs)
      elif split not in EXTRA_SPLITS.values():
        logging.warning("Split %s has no grasps (too few tools or grasps); leaving it out", split)
    return generators

  def _generate_examples(self, split: str, items, pairs):
    """items: [(group, tool, finger, grasp_id)] -> (key, example) per finger."""
    fingers = collections.defaultdict(list)
    for group, tool, finger, grasp_id in items:
      fingers[(group, tool, grasp_id)].append(finger)
    work = [(pairs[k], tuple(f)) for k, f in fingers.items()]
    results = self._convert(work)
    for (pair, _), (examples, error) in tqdm(zip(work, results), total=len(work),
                                             desc=f"convert {split}", unit=" grasps",
                                             leave=False):
      if error is not None:
        if not self._skip_bad:
          raise error
        self._skip(pair, error)
        continue
      yield from examples

  def _skip(self, pair: layout.Pair, error: layout.PairError) -> None:
    logging.warning("Skipping grasp %s/%d: %s", pair.tool, pair.grasp_id, error)
    for path in (pair.bubble_path, pair.gelslim_path):
      reason = str(error) if path in error.bad_files else (
          f"its partner {', '.join(error.bad_files)} is unusable")
      self._skipped.setdefault(path, layout.Skipped(path, reason))

  def _download_and_prepare(self, dl_manager, download_config):
    self._skipped = {}
    with _converter(self._spec, self._num_workers) as convert:
      self._convert = convert
      super()._download_and_prepare(dl_manager, download_config)
    self.info.metadata["num_skipped_files"] = len(self._skipped)
    # Still inside TFDS's incomplete.* folder here: the report appears with
    # the dataset, atomically, or not at all.
    from cttp_jax.data import stats as stats_lib  # pylint: disable=g-import-not-at-top
    stats_lib.write_json_atomic(os.path.join(os.fspath(self.data_path), SKIP_REPORT), {
        "skip_bad": self._skip_bad,
        "num_skipped_files": len(self._skipped),
        "skipped": [{"file": s.path, "reason": s.reason}
                    for s in sorted(self._skipped.values(), key=lambda s: s.path)],
    })


@contextlib.contextmanager
def _converter(spec: records.RecordSpec, num_workers: int
               ) -> Iterator[Callable[[Sequence], Iterable]]:
  """Yields a function mapping convert_pair over work items, in order."""
  fn = functools.partial(layout.convert_pair, spec)
  if num_workers <= 1:
    yield lambda work: map(fn, work)
    return
  pool = concurrent.futures.ProcessPoolExecutor(
      num_workers, mp_context=multiprocessing.get_context("spawn"),
      initializer=layout.init_worker)
  try:
    yield lambda work: _ordered_map(pool, fn, work, window=16 * num_workers)
  finally:
    # A fail-fast error must not wait for the rest of the split.
    pool.shutdown(wait=True, cancel_futures=True)


def _ordered_map(pool, fn, items, window: int):
  """pool.map with at most `window` results in flight, so memory stays bounded
  when the workers outpace the writer."""
  pending = collections.deque()
  for item in items:
    pending.append(pool.submit(fn, item))
    if len(pending) >= window:
      yield pending.popleft().result()
  while pending:
    yield pending.popleft().result()
