"""The raw Touch2Touch file tree (docs/paper_settings.md §1): paths, listing, pairing, reading, writing.

  train/bubbles/data/bubble_style_transfer_dataset_bubbles_<tool>/data_<i>.pt
  train/gelslims/data/gelslim_style_transfer_dataset_gelslim_<tool>/data_<i>.pt
  test/{train_only,test_only}/{bubbles,gelslims}/<tool>_data_<idx>.pt   (optional)

One `.pt` dict per grasp and sensor. A Bubble and a GelSlim file pair up when
they have the same *position* after sorting a tool's files by the last integer
in the file name, so `grasp_id` is that position (0, 1, ...), counted within
each folder group. The TFDS builder, the CLI, the benchmark and the tests all
go through this module. torch (the `[touch2touch]` extra) is imported only
when a file is read or written.
"""

from __future__ import annotations

import dataclasses
import os
import re
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from data_prep import data_warnings
from data_prep import records
# The real tool list and its seen/unseen split (docs/paper_settings.md §1); the simulator
# (data_prep/simulator/tools.py) models these tools under the same names, so both
# datasets share tool labels.
KNOWN_TOOLS: tuple[str, ...] = (
    "pattern_01_2_lines_angle_1", "pattern_02_2_lines_angle_2", "pattern_03_2_lines_angle_3",
    "pattern_04_3_lines_angle_1", "pattern_05_3_lines_angle_2", "pattern_06_5_lines_angle_1",
    "pattern_31_rod", "pattern_32", "pattern_33", "pattern_35", "pattern_36", "pattern_37")
UNSEEN_TOOLS: tuple[str, ...] = ("pattern_05_3_lines_angle_2", "pattern_35", "pattern_36")

TRAIN = "train"
EXTRA_GROUPS = ("train_only", "test_only")  # Under test/, optional.
GROUPS = (TRAIN,) + EXTRA_GROUPS
SENSOR_FOLDERS = ("bubbles", "gelslims")  # The real data's folder per sensor.
_TRAIN_DIRS = {  # sensor -> (folder under the root, tool folder prefix)
    "bubbles": (os.path.join("train", "bubbles", "data"), "bubble_style_transfer_dataset_bubbles_"),
    "gelslims": (os.path.join("train", "gelslims", "data"),
                 "gelslim_style_transfer_dataset_gelslim_"),
}
_EXTRA_FILE = re.compile(r"^(?P<tool>.+)_data_(?P<index>\d+)\.pt$")
_LAST_INT = re.compile(r"(\d+)(?!.*\d)")
_INSTALL_HINT = "Reading and writing Touch2Touch .pt files needs PyTorch: pip install -e .[touch2touch]"


class LayoutError(ValueError):
  """The raw tree is unusable as a whole; the message names the path."""


class PairError(records.RecordError):
  """A grasp pair is unusable. `bad_files` are the files at fault."""

  def __init__(self, message: str, bad_files: Sequence[str]):
    super().__init__(message)
    self.bad_files = tuple(bad_files)

  def __reduce__(self):  # Crosses process boundaries: keep `bad_files`.
    return PairError, (str(self), self.bad_files)


@dataclasses.dataclass(frozen=True)
class Pair:
  """One grasp: a Bubble file and its GelSlim partner."""
  group: str  # "train", or "train_only" / "test_only" from test/.
  tool: str
  grasp_id: int  # Position in the sorted order of the tool's files in its group.
  bubble_path: str
  gelslim_path: str


@dataclasses.dataclass(frozen=True)
class Skipped:
  """A file left out of the dataset (only with skip_bad)."""
  path: str
  reason: str


@dataclasses.dataclass
class RawTree:
  root: str
  pairs: list[Pair]
  skipped: list[Skipped]

  @property
  def tools(self) -> list[str]:
    return sorted({p.tool for p in self.pairs})

  def pairs_in(self, group: str) -> list[Pair]:
    return [p for p in self.pairs if p.group == group]


# --- Paths and sorting -------------------------------------------------------


def sensor_dir(root: str, sensor: str, tool: str, group: str = TRAIN) -> str:
  """The folder holding `tool`'s files of `sensor` ("bubbles" or "gelslims")."""
  if group == TRAIN:
    base, prefix = _TRAIN_DIRS[sensor]
    return os.path.join(root, base, prefix + tool)
  return os.path.join(root, "test", group, sensor)


def file_path(root: str, sensor: str, tool: str, index: int, group: str = TRAIN) -> str:
  name = f"data_{index}.pt" if group == TRAIN else f"{tool}_data_{index}.pt"
  return os.path.join(sensor_dir(root, sensor, tool, group), name)


def file_index(name: str) -> int:
  """The last integer in a file name: the pairing key (`data_12` before `data_100`)."""
  match = _LAST_INT.search(os.path.basename(name))
  if match is None:
    raise LayoutError(f"{name}: file name has no index number")
  return int(match.group(1))


def sort_by_index(paths: Iterable[str]) -> list[str]:
  """Sorts by file_index; two files with one index would make pairing ambiguous."""
  keyed = sorted((file_index(p), p) for p in paths)
  for (a_index, a), (b_index, b) in zip(keyed, keyed[1:]):
    if a_index == b_index:
      raise LayoutError(f"{a} and {b} have the same index {a_index}; pairing would be ambiguous")
  return [p for _, p in keyed]


def tool_names(found: Iterable[str]) -> list[str]:
  """Label names for a dataset: the known tools in their usual order (so labels
  match the simulated dataset's), then any other tools found, sorted."""
  found = set(found)
  return list(KNOWN_TOOLS) + sorted(found - set(KNOWN_TOOLS))


# --- Listing and pairing -----------------------------------------------------


def _pt_files(directory: str) -> list[str]:
  return [os.path.join(directory, n) for n in sorted(os.listdir(directory))
          if n.endswith(".pt") and not n.startswith(".")]


def _train_files(root: str, sensor: str) -> dict[str, list[str]]:
  """tool -> .pt files of one sensor in the train layout."""
  base, prefix = _TRAIN_DIRS[sensor]
  base = os.path.join(root, base)
  if not os.path.isdir(base):
    return {}
  out = {}
  for name in sorted(os.listdir(base)):
    path = os.path.join(base, name)
    if not os.path.isdir(path):
      continue
    if not name.startswith(prefix) or name == prefix:
      data_warnings.warn(f"Ignoring {path}: not a {prefix}<tool> folder")
      continue
    out[name[len(prefix):]] = _pt_files(path)
  return out


def _extra_files(root: str, group: str, sensor: str) -> tuple[dict[str, list[str]], list[str]]:
  """tool -> .pt files of test/<group>/<sensor>; also the misnamed .pt files."""
  directory = os.path.join(root, "test", group, sensor)
  out, misnamed = {}, []
  if os.path.isdir(directory):
    for path in _pt_files(directory):
      match = _EXTRA_FILE.match(os.path.basename(path))
      if match:
        out.setdefault(match.group("tool"), []).append(path)
      else:
        misnamed.append(path)
  return out, misnamed


class _Problems:
  """Fail-fast raises at the first problem; skip_bad collects every file."""

  def __init__(self, skip_bad: bool):
    self.skip_bad = skip_bad
    self.skipped: list[Skipped] = []

  def report(self, message: str, files: Sequence[str]) -> None:
    if not self.skip_bad:
      raise LayoutError(message)
    data_warnings.warn(f"Skipping {len(files)} file(s): {message}")
    self.skipped += [Skipped(f, message) for f in files]


def _pair_tool(root: str, group: str, tool: str, bubble_files: list[str],
               gelslim_files: list[str], problems: _Problems) -> list[Pair]:
  try:
    bubble_files, gelslim_files = sort_by_index(bubble_files), sort_by_index(gelslim_files)
  except LayoutError as e:
    problems.report(f"tool {tool!r} ({group}): {e}", bubble_files + gelslim_files)
    return []
  if len(bubble_files) != len(gelslim_files):
    # Pairing is by position, so one missing file would shift every later pair.
    problems.report(
        f"tool {tool!r} ({group}): {len(bubble_files)} Bubble file(s) in "
        f"{sensor_dir(root, 'bubbles', tool, group)} but {len(gelslim_files)} GelSlim file(s) "
        f"in {sensor_dir(root, 'gelslims', tool, group)}; files pair by position, so the "
        "counts must match", bubble_files + gelslim_files)
    return []
  if not bubble_files:
    data_warnings.warn(f"Tool {tool!r} ({group}) has no .pt files; leaving it out")
  if [file_index(p) for p in bubble_files] != [file_index(p) for p in gelslim_files]:
    data_warnings.warn(f"Tool {tool!r} ({group}): Bubble and GelSlim file numbers differ; "
                       "pairing by position as the authors do (the pose check still applies)")
  return [Pair(group, tool, i, b, g)
          for i, (b, g) in enumerate(zip(bubble_files, gelslim_files))]


def check_manual_dir(root: str) -> str:
  """Up-front checks with a message naming the path; returns the absolute path."""
  root = os.path.abspath(os.path.expanduser(root))
  if not os.path.exists(root):
    raise LayoutError(f"Manual directory {root} does not exist; put the Touch2Touch files there "
                      "(train/bubbles/..., train/gelslims/...)")
  if not os.path.isdir(root):
    raise LayoutError(f"Manual directory {root} is not a directory")
  if not os.listdir(root):
    raise LayoutError(f"Manual directory {root} is empty; put the Touch2Touch files there "
                      "(train/bubbles/..., train/gelslims/...)")
  return root


def discover(root: str, skip_bad: bool = False) -> RawTree:
  """Lists and pairs every grasp under `root` (no file is opened).

  Fail-fast by default (LayoutError); with `skip_bad`, files that cannot be
  paired are listed in `RawTree.skipped` instead.
  """
  root = check_manual_dir(root)
  problems = _Problems(skip_bad)
  bubbles, gelslims = _train_files(root, "bubbles"), _train_files(root, "gelslims")
  if not bubbles and not gelslims:
    raise LayoutError(
        f"{root}: no tool folders found; expected "
        f"{sensor_dir(root, 'bubbles', '<tool>')}/data_<i>.pt and "
        f"{sensor_dir(root, 'gelslims', '<tool>')}/data_<i>.pt")
  pairs = []
  for tool in sorted(set(bubbles) | set(gelslims)):
    pairs += _pair_tool(root, TRAIN, tool, bubbles.get(tool, []), gelslims.get(tool, []),
                        problems)
  for group in EXTRA_GROUPS:
    (b_files, b_bad), (g_files, g_bad) = (_extra_files(root, group, s) for s in SENSOR_FOLDERS)
    for path in b_bad + g_bad:
      problems.report(f"{path}: file name does not match <tool>_data_<idx>.pt", [path])
    for tool in sorted(set(b_files) | set(g_files)):
      pairs += _pair_tool(root, group, tool, b_files.get(tool, []), g_files.get(tool, []),
                          problems)
  if not pairs:
    raise LayoutError(f"{root}: no usable Bubble/GelSlim file pairs")
  unknown = sorted({p.tool for p in pairs} - set(KNOWN_TOOLS))
  if unknown:
    data_warnings.warn(f"Tool(s) {', '.join(unknown)} are not among the 12 real tools "
                       "(docs/paper_settings.md §1); treating them as seen tools")
  return RawTree(root, pairs, problems.skipped)


# --- Reading ------------------------------------------------------------------


def require_torch():
  try:
    import torch  # pylint: disable=g-import-not-at-top
  except ImportError as e:
    raise ImportError(_INSTALL_HINT) from e
  return torch


def load_record(path: str) -> Any:
  """torch.load on CPU with weights_only (no pickled code runs)."""
  torch = require_torch()
  try:
    return torch.load(path, map_location="cpu", weights_only=True)
  except Exception as e:  # pylint: disable=broad-except
    first_line = (str(e).strip().splitlines() or [""])[0][:200]
    raise PairError(f"{path}: unreadable or corrupt .pt file ({type(e).__name__}: {first_line})",
                    [path]) from e


def read_pair(pair: Pair, spec: records.RecordSpec
              ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
  """Loads and validates both files of a pair; raises PairError naming the file."""
  def load(path, fields):
    try:
      return records.validate_record(load_record(path), fields, path)
    except PairError:
      raise
    except records.RecordError as e:
      raise PairError(str(e), [path]) from e
  bubble = load(pair.bubble_path, spec.bubble_fields())
  gelslim = load(pair.gelslim_path, spec.gelslim_fields())
  try:
    records.check_pair(bubble, gelslim, pair.bubble_path, pair.gelslim_path, spec.pose_tolerance)
  except records.RecordError as e:
    raise PairError(str(e), [pair.bubble_path, pair.gelslim_path]) from e
  return bubble, gelslim


def example_key(tool: str, finger: str, grasp_id: int) -> str:
  return f"{tool}/{finger}/{grasp_id:05d}"


def convert_pair(spec: records.RecordSpec, pair: Pair
                 ) -> tuple[list[tuple[str, dict[str, Any]]], PairError | None]:
  """pair -> ([(key, example)] for both fingers, None), or ([], error).

  Both fingers of a grasp are always in one split. Returns the error rather
  than raising, so a process pool can hand it back and the caller decides
  between fail-fast and skipping.
  """
  try:
    bubble, gelslim = read_pair(pair, spec)
  except PairError as e:
    return [], e
  return [(example_key(pair.tool, records.FINGER_NAMES[finger], pair.grasp_id), ex)
          for finger, ex in records.pair_to_examples(bubble, gelslim, pair.tool, pair.grasp_id)
          ], None


def init_worker() -> None:
  """One conversion per process: keep torch and OpenCV single-threaded."""
  import cv2  # pylint: disable=g-import-not-at-top
  cv2.setNumThreads(1)
  require_torch().set_num_threads(1)


# --- Writing (tests, the benchmark and `cttp-data simulate-raw`) ---------------


@dataclasses.dataclass(frozen=True)
class RawGrasp:
  """One grasp to write: its two records and the number in its file names."""
  tool: str
  bubble: Mapping[str, Any]
  gelslim: Mapping[str, Any]
  index: int
  gelslim_index: int | None = None  # Defaults to `index`.
  group: str = TRAIN


def write_record(path: str, record: Mapping[str, Any], gelslim_dtype: str = "float32") -> None:
  """torch.save of a dict of tensors. GelSlim frames become `gelslim_dtype`
  (float32 0..255, as the lab's files likely hold, or uint8)."""
  torch = require_torch()
  tensors = {}
  for key, value in record.items():
    value = np.asarray(value)
    if key in ("gelslim", "gelslim_ref"):
      value = value.astype(gelslim_dtype)
    tensors[key] = torch.from_numpy(np.ascontiguousarray(value))
  os.makedirs(os.path.dirname(path), exist_ok=True)
  torch.save(tensors, path)


# Written by `cttp-data simulate-raw` at a tree's root: its files are simulated, so their
# statistics are not compared with the lab's published ones when it is built.
SIMULATED_MARKER = "simulated.json"


def is_simulated(root: str) -> bool:
  """Whether the raw tree at `root` was written by the simulator (SIMULATED_MARKER)."""
  return os.path.isfile(os.path.join(root, SIMULATED_MARKER))


def write_raw_tree(grasps: Iterable[RawGrasp], root: str, gelslim_dtype: str = "float32"
                   ) -> list[tuple[str, str]]:
  """Writes grasps in the real layout, in the order given (so a test can make
  creation order differ from numeric order). Returns (bubble, gelslim) paths."""
  paths = []
  for g in grasps:
    gelslim_index = g.index if g.gelslim_index is None else g.gelslim_index
    b_path = file_path(root, "bubbles", g.tool, g.index, g.group)
    g_path = file_path(root, "gelslims", g.tool, gelslim_index, g.group)
    write_record(b_path, g.bubble)
    write_record(g_path, g.gelslim, gelslim_dtype)
    paths.append((b_path, g_path))
  return paths
