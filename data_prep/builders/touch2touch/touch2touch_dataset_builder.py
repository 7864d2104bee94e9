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
import multiprocessing
import os
from typing import Callable, Iterable, Iterator, Sequence

import tensorflow_datasets as tfds
from tqdm import tqdm

from data_prep import builders
from data_prep import data_warnings
from data_prep import files
from data_prep import norm_stats
from data_prep import records
from data_prep import schema
from data_prep import sensors as sensors_lib
from data_prep import splits as splits_lib
from data_prep import touch2touch_layout as layout

SKIP_REPORT = "skipped_files.json"
EXTRA_SPLITS = {group: f"extra_{group}" for group in layout.EXTRA_GROUPS}


def default_workers() -> int:
  # The TFDS writer runs in the main process and caps the speed-up; each
  # worker also holds its own torch.
  return min(4, os.cpu_count() or 1)


class Builder(builders.Announced, tfds.core.GeneratorBasedBuilder):
  """Real paired touches, one example per finger of each grasp."""

  SOURCE = "converted from the manual directory's files; nothing is downloaded"

  VERSION = tfds.core.Version("2.0.0")
  RELEASE_NOTES = {
      "1.0.0": "Initial release: converter for the lab's raw .pt files, the authors' splits, "
               "optional test/{train_only,test_only} files as extra splits.",
      "2.0.0": "splits: grasp-level. Exactly the authors' splits (docs/paper_settings.md §1): "
               "one torch random_split permutation (seed 0) per subset over all tools' "
               "grasps, shared by both fingers; 1.0.0 split each tool and finger apart, so a "
               "grasp's two fingers could land in train and test. GelSlim frames with "
               "non-integer values are rejected instead of rounded. cttp_stats.json is "
               "written at build time and compared with the published statistics.",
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
               file_format=None, compare_published: bool = True, **kwargs):
    """`tool_names`: label names (default: the 12 of docs/paper_settings.md §1; the CLI adds any other
    tool folders it finds). `skip_bad`: leave out unusable files and list them
    in skipped_files.json instead of failing. `num_workers`: conversion
    processes (default: up to 4). `spec`: expected image sizes (default: the
    real sensors'). `compare_published`: warn where the normalisation statistics
    differ from the published ones (the CLI turns it off for simulated files)."""
    self._tool_names = list(tool_names or layout.tool_names(()))
    self._skip_bad = skip_bad
    self._num_workers = num_workers if num_workers is not None else default_workers()
    self._spec = spec or records.RecordSpec()
    self._compare_published = compare_published
    self._skipped: dict[str, layout.Skipped] = {}
    self._convert: Callable | None = None
    # array_record by default: the input pipeline needs random access.
    super().__init__(file_format=file_format or "array_record", **kwargs)

  def _info(self) -> tfds.core.DatasetInfo:
    shapes = {"bubble": self._spec.bubble_shape, "gelslim": self._spec.gelslim_shape}
    return self.dataset_info_from_configs(
        features=schema.features(self._tool_names, shapes),
        supervised_keys=None,
        homepage="https://www.mmintlab.com/research/cttp/",
        metadata=tfds.core.MetadataDict(
            source="touch2touch",
            seen_tools=[t for t in self._tool_names if t not in layout.UNSEEN_TOOLS],
            unseen_tools=[t for t in self._tool_names if t in layout.UNSEEN_TOOLS],
            bubble_shape=list(self._spec.bubble_shape),
            gelslim_shape=list(self._spec.gelslim_shape),
            sensors=sensors_lib.metadata_entries(shapes),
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

    backend = splits_lib.default_backend()
    assignment = self._assign_splits(tree, backend)
    self.info.metadata.update(
        manual_dir=os.path.abspath(tree.root),  # What a rebuild reads (builders.rebuild_command).
        tools_found=tree.tools,
        grasps_per_tool={g: dict(collections.Counter(p.tool for p in tree.pairs_in(g)))
                         for g in layout.GROUPS},
        skip_bad=self._skip_bad,
        **splits_lib.split_metadata(backend))
    generators = {}
    for split, items in assignment.items():
      if items:
        generators[split] = self._generate_examples(split, items, pairs)
      elif split not in EXTRA_SPLITS.values():
        data_warnings.warn(f"Split {split} has no grasps (too few tools or grasps); leaving it out")
    return generators

  def _assign_splits(self, tree: layout.RawTree, backend: str
                     ) -> dict[str, list[tuple[str, str, int]]]:
    """split -> [(group, tool, grasp_id)]; a grasp stands for both its fingers.

    Every grasp position of train/ takes part in the assignment, so skipping a
    bad pair later never moves another grasp to a different split. Tools
    concatenate in label order: the authors' config order for the 12 known
    tools, then any other (seen) tool."""
    grasps_by_tool = collections.defaultdict(list)
    for p in tree.pairs_in(layout.TRAIN):
      grasps_by_tool[p.tool].append(p.grasp_id)
    seen = [t for t in self._tool_names if t not in layout.UNSEEN_TOOLS]
    unseen = [t for t in self._tool_names if t in layout.UNSEEN_TOOLS]
    assignment = {split: [(layout.TRAIN, tool, g) for tool, g in grasps]
                  for split, grasps in splits_lib.assign_splits(
                      grasps_by_tool, seen, unseen, backend=backend).items()}
    for group, split in EXTRA_SPLITS.items():
      assignment[split] = [(group, p.tool, p.grasp_id) for p in tree.pairs_in(group)]
    return assignment

  def _generate_examples(self, split: str, items, pairs):
    """items: [(group, tool, grasp_id)] -> (key, example) for both fingers of each."""
    work = [pairs[item] for item in items]
    results = self._convert(work)
    for pair, (examples, error) in tqdm(zip(work, results), total=len(work),
                                        desc=f"convert {split}", unit=" grasps", leave=False):
      if error is not None:
        if not self._skip_bad:
          raise error
        self._skip(pair, error)
        continue
      yield from examples

  def _skip(self, pair: layout.Pair, error: layout.PairError) -> None:
    data_warnings.warn(f"Skipping grasp {pair.tool}/{pair.grasp_id}: {error}")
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
    files.write_json_atomic(os.path.join(os.fspath(self.data_path), SKIP_REPORT), {
        "skip_bad": self._skip_bad,
        "num_skipped_files": len(self._skipped),
        "skipped": [{"file": s.path, "reason": s.reason}
                    for s in sorted(self._skipped.values(), key=lambda s: s.path)],
    })

  def download_and_prepare(self, **kwargs):
    super().download_and_prepare(**kwargs)
    stats, computed = norm_stats.ensure_stats(self.data_path)
    if computed and self._compare_published:
      norm_stats.warn_if_unlike_published(stats, os.fspath(self.data_path))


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
