"""Checking a built dataset's shards against its dataset_info.json.

    problems = verify.check_dataset(version_dir)              # cheap: opens each shard
    problems = verify.check_dataset(version_dir, full=True)   # reads every record

Each problem names the split and the shard file. The cheap check opens every
array_record shard (its footer and index) and compares its record count with
the split's `shardLengths`; a truncated or missing shard fails it. The full
check also reads every record, which finds damage inside a shard (a chunk
whose hash does not match). It reads TFDS's files only (no TFDS import), so
`cttp-data verify` and `cttp_jax.data.dataset.open_dataset` share it.
"""

from __future__ import annotations

import json
import os
import re
from typing import Iterator

INFO_FILE = "dataset_info.json"
_READ_CHUNK = 64  # Records per read in the full check (bounded memory).


def _shard_name(template: str, name: str, split: str, file_format: str, index: int,
                count: int) -> str:
  fields = {"DATASET": name, "SPLIT": split, "FILEFORMAT": file_format,
            "SHARD_INDEX": f"{index:05d}", "NUM_SHARDS": f"{count:05d}",
            "SHARD_X_OF_Y": f"{index:05d}-of-{count:05d}"}
  return re.sub(r"\{(\w+)\}", lambda m: fields[m.group(1)], template)


def read_info(directory: str) -> dict:
  path = os.path.join(directory, INFO_FILE)
  try:
    with open(path) as f:
      return json.load(f)
  except (OSError, json.JSONDecodeError) as e:
    raise ValueError(f"{path}: cannot read the dataset's metadata ({e})") from e


def shards(directory: str) -> Iterator[tuple[str, str, int, str]]:
  """(split, shard path, expected records, file format) of every shard `dataset_info.json`
  lists."""
  info = read_info(directory)
  file_format = info.get("fileFormat", "tfrecord")
  for split in info.get("splits", []):
    lengths = [int(n) for n in split.get("shardLengths", [])]
    template = split.get("filepathTemplate", "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}")
    for i, expected in enumerate(lengths):
      name = _shard_name(template, info["name"], split["name"], file_format, i, len(lengths))
      yield split["name"], os.path.join(directory, name), expected, file_format


def check_shard(path: str, expected: int, file_format: str = "array_record",
                full: bool = False) -> str | None:
  """What is wrong with one shard, or None."""
  if not os.path.isfile(path):
    return "missing"
  if file_format != "array_record":
    return None  # Other formats (tfrecord) have no index to check cheaply.
  from array_record.python import array_record_module  # pylint: disable=g-import-not-at-top
  reader = array_record_module.ArrayRecordReader(path)
  if not reader.ok():  # Closing it would raise the reader's error; it holds no more than the file.
    return (f"unreadable array_record file ({os.path.getsize(path)} bytes; truncated or "
            "overwritten?)")
  try:
    found = reader.num_records()
    if found != expected:
      return f"{found} records, dataset_info.json says {expected}"
    if full:
      for start in range(0, found, _READ_CHUNK):
        reader.read(list(range(start, min(start + _READ_CHUNK, found))))
  except RuntimeError as e:  # Riegeli reports damage as RuntimeError.
    return f"damaged ({str(e).splitlines()[0][:200]})"
  finally:
    try:
      reader.close()
    except RuntimeError:
      pass  # The error is the one reported above.
  return None


def check_dataset(directory: str, full: bool = False) -> list[str]:
  """One line per damaged shard: `split 'S' shard PATH: problem`; [] when all are good."""
  problems = []
  for split, path, expected, file_format in shards(directory):
    problem = check_shard(path, expected, file_format, full)
    if problem:
      problems.append(f"split {split!r} shard {path}: {problem}")
  return problems
