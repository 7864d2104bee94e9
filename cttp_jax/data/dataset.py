"""Opening a built paired-touch dataset by its directory (no builder import)."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
from typing import Any
import warnings

import tensorflow_datasets as tfds

# The shard check is the data side's (no cttp_jax import there), shared with `cttp-data verify`.
from data_prep import sensors as sensors_lib
from data_prep import verify as verify_lib

# Besides each listed sensor's frame and reference (data_prep/sensors.py).
REQUIRED_FEATURES = ("tool", "finger", "grasp_id", "pose")
# The builders' current VERSIONs (data_prep/builders/*; a test keeps them equal).
# 2.0.0 made the splits grasp-level: in older builds a grasp's two fingers could
# be in train and test.
CURRENT_VERSIONS = {"synthetic_touch": "2.0.0", "touch2touch": "2.0.0"}


class DatasetError(ValueError):
  """A dataset directory is missing, incomplete or not a paired-touch dataset."""


class OutdatedDatasetWarning(UserWarning):
  """The dataset was built by an older builder version than the current one."""


def _version_key(directory: str) -> tuple[int, ...] | None:
  try:
    return tuple(int(x) for x in os.path.basename(directory).split("."))
  except ValueError:
    return None


def _newest_version(found: list[str]) -> str | None:
  """The highest version folder when all of `found` are versions of one dataset
  (a rebuild with a newer builder writes beside the old one)."""
  keys = [_version_key(d) for d in found]
  if None in keys or len({os.path.dirname(d) for d in found}) != 1:
    return None
  return max(zip(keys, found))[1]


def resolve_dataset_dir(path: str) -> str:
  """Accepts the version directory itself or any parent holding exactly one."""
  path = os.path.abspath(os.path.expanduser(path))
  if not os.path.isdir(path):
    raise DatasetError(f"Dataset directory {path} does not exist")
  if os.path.exists(os.path.join(path, "dataset_info.json")):
    return path
  found = []
  for root, dirs, files in os.walk(path):
    dirs[:] = [d for d in dirs if not d.startswith("incomplete.") and d != "downloads"]
    if "dataset_info.json" in files:
      found.append(root)
  if not found:
    raise DatasetError(f"No built dataset (dataset_info.json) under {path}")
  if len(found) > 1:
    newest = _newest_version(found)
    if newest is None:
      raise DatasetError(f"Several datasets under {path}; pass one of: " +
                         ", ".join(sorted(found)))
    return newest
  return found[0]


@dataclasses.dataclass(frozen=True)
class PairedDataset:
  """A built dataset: its directory, TFDS info and random-access splits."""
  directory: str

  @functools.cached_property
  def builder(self) -> tfds.core.DatasetBuilder:
    try:
      return tfds.builder_from_directory(self.directory)
    except Exception as e:  # pylint: disable=broad-except
      raise DatasetError(f"{self.directory}: cannot read dataset metadata ({e})") from e

  @property
  def info(self) -> tfds.core.DatasetInfo:
    return self.builder.info

  @property
  def splits(self) -> tuple[str, ...]:
    return tuple(self.info.splits.keys())

  @property
  def tool_names(self) -> tuple[str, ...]:
    return tuple(self.info.features["tool"].names)

  @property
  def metadata(self) -> dict[str, Any]:
    return dict(self.info.metadata or {})

  @functools.cached_property
  def sensors(self) -> tuple[sensors_lib.DatasetSensor, ...]:
    """The dataset's sensors, in its order: metadata["sensors"], or for datasets
    built before that list existed the Bubble and the GelSlim."""
    features = self.info.features
    entries = self.metadata.get("sensors")
    legacy = {n: features[n].shape[:2] for n in sensors_lib.TOUCH2TOUCH if n in features}
    if entries is None and len(legacy) < len(sensors_lib.TOUCH2TOUCH):
      missing = [n for n in sensors_lib.TOUCH2TOUCH if n not in legacy]
      raise DatasetError(f"{self.directory}: not a paired-touch dataset, missing feature(s) "
                         f"{', '.join(missing)} (and no metadata 'sensors' list)")
    try:
      return sensors_lib.from_metadata(entries, self.directory, legacy)
    except sensors_lib.SensorError as e:
      raise DatasetError(str(e)) from e

  @property
  def sensor_names(self) -> tuple[str, ...]:
    return tuple(s.name for s in self.sensors)

  def sensor(self, name: str) -> sensors_lib.DatasetSensor:
    for s in self.sensors:
      if s.name == name:
        return s
    raise DatasetError(f"{self.directory}: dataset has no sensor {name!r}; it has "
                       f"{', '.join(self.sensor_names)}")

  def num_examples(self, split: str) -> int:
    self._check_split(split)
    return self.info.splits[split].num_examples

  def _check_split(self, split: str) -> None:
    """`split` is one split or several joined by '+' (read one after the other, as TFDS
    reads them: e.g. a config's data.train_split "train+extra_tools_train")."""
    missing = [part for part in split.split("+") if part not in self.info.splits]
    if missing:
      raise DatasetError(f"{self.directory}: dataset has no split {missing[0]!r}"
                         + (f" (in {split!r})" if "+" in split else "")
                         + f"; it has {', '.join(self.splits)}")

  def source(self, split: str):
    """A random-access source of decoded examples (numpy), as grain wants."""
    self._check_split(split)
    return self.builder.as_data_source(split=split)

  def fingerprint(self) -> str:
    """Identifies the dataset's content (name, config, version, split sizes)."""
    sizes = {s: self.info.splits[s].num_examples for s in self.splits}
    return json.dumps({"name": self.info.name, "config": self.info.config_name,
                       "version": str(self.info.version), "splits": sizes}, sort_keys=True)

  def record(self) -> dict[str, Any]:
    """What results record of the dataset they were computed on: its directory, name,
    config, version and a sha256 over `fingerprint()` and every shard's name and size."""
    digest = hashlib.sha256(self.fingerprint().encode())
    for split, path, expected, _ in verify_lib.shards(self.directory):
      size = os.path.getsize(path) if os.path.exists(path) else -1
      digest.update(f"{split}/{os.path.basename(path)}/{expected}/{size}".encode())
    return {"dir": self.directory, "name": self.info.name, "config": self.info.config_name,
            "version": str(self.info.version), "fingerprint": digest.hexdigest()}


def _data_dir(ds: PairedDataset) -> str | None:
  """The --data-dir a dataset was built into: <data_dir>/<name>[/<config>]/<version>; None
  for one moved out of that layout (a rebuild could not write in its place)."""
  expected = [str(ds.info.version)] + ([ds.info.config_name] if ds.info.config_name else [])
  path = ds.directory
  for name in expected + [ds.info.name]:
    if os.path.basename(path) != name:
      return None
    path = os.path.dirname(path)
  return path


def warn_if_outdated(ds: PairedDataset) -> bool:
  """Warns (and returns True) when `ds` is older than its builder's current version."""
  name, found = ds.info.name, str(ds.info.version)
  current = CURRENT_VERSIONS.get(name)
  if current is None or tfds.core.Version(found) >= tfds.core.Version(current):
    return False
  command = rebuild_command(ds) or "cttp-data build ... --data-dir DIR"
  warnings.warn(
      f"{ds.directory}: {name} version {found} is older than the current version {current}, "
      f"whose splits are grasp-level (in {found} a grasp's two fingers could be in train and "
      f"test, so results on it are inflated). Rebuild it: {command} (the new version is "
      "written beside the old one and opened in its place)", OutdatedDatasetWarning,
      stacklevel=3)
  return True


def rebuild_command(ds: PairedDataset) -> str | None:
  """The command that builds `ds` again in its place (data_prep/builders), or None."""
  from data_prep import builders  # pylint: disable=g-import-not-at-top
  data_dir = _data_dir(ds)
  if data_dir is None:
    return None
  return builders.rebuild_command(ds.info.name, ds.info.config_name, ds.metadata, data_dir)


def _rebuild_command(ds: PairedDataset) -> str:
  command = rebuild_command(ds)
  return f"rebuild it: {command}" if command else "rebuild it (cttp-data build)"


def check_shards(ds: PairedDataset) -> None:
  """Raises DatasetError naming each damaged shard and its split (the cheap check of
  data_prep/verify.py: every shard opens and holds the records dataset_info.json says)."""
  problems = verify_lib.check_dataset(ds.directory)
  if problems:
    raise DatasetError(f"{ds.directory}: damaged dataset: {'; '.join(problems)}. Restore the "
                       f"files or {_rebuild_command(ds)}")


def damaged_read(ds: PairedDataset, error: BaseException) -> DatasetError:
  """The DatasetError for a read that failed inside a shard (Riegeli's RuntimeError:
  a chunk whose hash does not match, which the cheap check at open cannot see): every
  shard read in full to name the damaged ones, and the rebuild command."""
  problems = verify_lib.check_dataset(ds.directory, full=True)
  detail = "; ".join(problems) if problems else str(error).splitlines()[0][:200]
  return DatasetError(f"{ds.directory}: damaged dataset (found while reading it): {detail}. "
                      f"Restore the files or {_rebuild_command(ds)}")


def open_dataset(path: str) -> PairedDataset:
  """The dataset at `path`, its features and shards checked (DatasetError otherwise)."""
  ds = PairedDataset(resolve_dataset_dir(path))
  sensor_features = [k for s in ds.sensors for k in (s.name, s.spec.reference_key)]
  missing = [f for f in sensor_features + list(REQUIRED_FEATURES) if f not in ds.info.features]
  if missing:
    raise DatasetError(f"{ds.directory}: not a paired-touch dataset, missing feature(s) "
                       f"{', '.join(missing)}")
  check_shards(ds)
  warn_if_outdated(ds)
  return ds
