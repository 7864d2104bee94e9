"""Croissant (mlcommons.org/croissant) JSON-LD for a release, written and read with mlcroissant.

The distribution lists labels.csv and every TFDS shard with its SHA-256; the
record set `examples` reads labels.csv (split, index, tool, finger, grasp id,
pose), so any Croissant reader gets the labels. The frames stay in the
array_record shards, which Croissant readers cannot decode: open them with TFDS.
"""

from __future__ import annotations

import datetime
import json
import os
from typing import Any, Callable

FILE = "croissant.json"
RECORD_SET = "examples"
_LICENSE = "https://www.apache.org/licenses/LICENSE-2.0"


def _field(mlc, column: str, value: Any):
  kind = mlc.DataType.INTEGER if isinstance(value, int) else (
      mlc.DataType.FLOAT if isinstance(value, float) else mlc.DataType.TEXT)
  return mlc.Field(id=f"{RECORD_SET}/{column}", name=column, data_types=[kind],
                   source=mlc.Source(file_object="labels", extract=mlc.Extract(column=column)))


def write(release: str, info, rows: list[dict[str, Any]], labels_file: str, version_dir: str,
          sha256: Callable[[str], str]) -> str:
  """Writes release/croissant.json; returns its path."""
  import mlcroissant as mlc  # pylint: disable=g-import-not-at-top
  labels_path = os.path.join(release, labels_file)
  distribution = [mlc.FileObject(id="labels", name="labels", content_url=labels_file,
                                 encoding_formats=["text/csv"], sha256=sha256(labels_path))]
  for name in sorted(os.listdir(version_dir)):
    path = os.path.join(version_dir, name)
    if ".array_record-" in name:
      distribution.append(mlc.FileObject(
          id=name, name=name, content_url=os.path.relpath(path, release),
          encoding_formats=["application/x-array-record"], sha256=sha256(path),
          description="A TFDS shard (array_record of serialised examples)"))
  metadata = mlc.Metadata(
      name=f"{info.name}_{info.config_name}" if info.config_name else info.name,
      description=info.description or info.name, version=str(info.version),
      license=[_LICENSE], url="https://mlcommons.org/croissant/",  # No hosted page of its own.
      cite_as=info.citation or None, distribution=distribution,
      date_published=datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0),
      record_sets=[mlc.RecordSet(id=RECORD_SET, name=RECORD_SET,
                                 description="One row per example: its split and labels",
                                 fields=[_field(mlc, k, v) for k, v in rows[0].items()])])
  path = os.path.join(release, FILE)
  with open(path, "w") as f:
    json.dump(metadata.to_json(), f, indent=2, default=str)
  return path


def check(path: str, labels: list[dict[str, str]], num_records: int) -> list[str]:
  """Validates the Croissant file with mlcroissant and reads its first records,
  which must equal labels.csv's rows (the schema and the values)."""
  import mlcroissant as mlc  # pylint: disable=g-import-not-at-top
  try:
    dataset = mlc.Dataset(jsonld=path)
  except mlc.ValidationError as e:
    return [f"{path}: not valid Croissant: {str(e).splitlines()[0]}"]
  problems = []
  expected = list(labels[0]) if labels else []
  try:
    for i, record in enumerate(dataset.records(record_set=RECORD_SET)):
      if i == num_records:
        break
      got = {k.split("/", 1)[-1]: (v.decode() if isinstance(v, bytes) else v)
             for k, v in record.items()}
      if sorted(got) != sorted(expected):
        return [f"{path}: schema mismatch: record set {RECORD_SET!r} has fields {sorted(got)}, "
                f"labels.csv has {sorted(expected)}"]
      wrong = [k for k in expected if str(got[k]) != labels[i][k] and not _same_number(got[k], labels[i][k])]
      if wrong:
        problems.append(f"{path}: record {i} differs from labels.csv in {wrong}")
  except Exception as e:  # pylint: disable=broad-except
    problems.append(f"{path}: mlcroissant cannot read records: {type(e).__name__}: {e}")
  return problems


def _same_number(a, b: str) -> bool:
  try:
    return abs(float(a) - float(b)) <= 1e-6 * max(1.0, abs(float(b)))
  except (TypeError, ValueError):
    return False
