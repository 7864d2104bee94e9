"""A built dataset as a release to share, and the check of one.

    publish.publish(data_dir, release_dir)      # what `cttp-data publish` runs
    problems = publish.verify_release(release)  # what `cttp-data verify RELEASE` runs

A release directory holds:
  <name>/<config>/<version>/   the TFDS directory as built (open it with
                               tfds.builder_from_directory or tfds.data_source)
  README.md                    the dataset card: the builder's card, then the
                               measured statistics, split sizes, tools, sensors,
                               release notes and a contact sheet (contact_sheet.png)
  CITATIONS.bib                the builder's citations
  labels.csv                   one row per example: split, index, labels, pose
  croissant.json               Croissant JSON-LD (croissant.py), written with mlcroissant
  SHA256SUMS                   `sha256  path` of every other file (sha256sum -c reads it)
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
from typing import Any

import numpy as np

from data_prep import croissant
from data_prep import sensors as sensors_lib
from data_prep import verify as verify_lib

CHECKSUMS = "SHA256SUMS"
CARD, CITATIONS, LABELS, SHEET = "README.md", "CITATIONS.bib", "labels.csv", "contact_sheet.png"
STATS_FILE = "cttp_stats.json"  # Written beside the shards by the builders (norm_stats.py).
_BUILDERS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "builders")


class PublishError(ValueError):
  """A dataset that cannot be published, or a release that fails its check."""


def find_version_dir(path: str) -> str:
  """The one built dataset version directory at or under `path`."""
  path = os.path.abspath(os.path.expanduser(path))
  found = []
  for root, dirs, files in os.walk(path):
    dirs[:] = sorted(d for d in dirs if not d.startswith("incomplete.") and d != "downloads")
    if verify_lib.INFO_FILE in files:
      found.append(root)
  if not found:
    raise PublishError(f"{path}: no built dataset ({verify_lib.INFO_FILE}) under it")
  if len(found) > 1:
    raise PublishError(f"{path}: several datasets under it; pass one of: {', '.join(found)}")
  return found[0]


def sha256(path: str) -> str:
  digest = hashlib.sha256()
  with open(path, "rb") as f:
    for block in iter(lambda: f.read(1 << 20), b""):
      digest.update(block)
  return digest.hexdigest()


def _label_rows(builder) -> list[dict[str, Any]]:
  features = builder.info.features
  rows = []
  for split in builder.info.splits:
    source = builder.as_data_source(split=split)
    for i in range(len(source)):
      ex = source[i]
      row = {"split": split, "index": i, "tool": features["tool"].int2str(int(ex["tool"])),
             "finger": features["finger"].int2str(int(ex["finger"])),
             "grasp_id": int(ex["grasp_id"])}
      row.update({f"pose_{k}": float(v) for k, v in sorted(ex["pose"].items())})
      rows.append(row)
  return rows


def _write_labels(path: str, rows: list[dict[str, Any]]) -> None:
  with open(path, "w", newline="") as f:
    writer = csv.DictWriter(f, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)


def _sensors(info) -> tuple[sensors_lib.DatasetSensor, ...]:
  """The dataset's sensors: its metadata's list, or the two Touch2Touch sensors of a
  dataset built before that list existed."""
  legacy = {n: info.features[n].shape[:2] for n in sensors_lib.TOUCH2TOUCH if n in info.features}
  return sensors_lib.from_metadata((info.metadata or {}).get("sensors"), info.name, legacy)


def _panels(spec: sensors_lib.SensorSpec, ex) -> list[tuple[np.ndarray, str]]:
  """(image, title) of one sensor's contact-sheet panels: a depth sensor's imprint in
  mm; an RGB sensor's frame and its difference from the unpressed frame (x3)."""
  if spec.kind == "depth":
    return [(ex[spec.name] * 1e3, "imprint (mm)")]
  diff = (ex[spec.name].astype(np.float32) - ex[spec.reference_key]) / 255
  return [(ex[spec.name], spec.short_title),
          (np.clip(0.5 + 3 * diff, 0, 1), f"{spec.short_title} - ref (x3)")]


def _write_sheet(builder, path: str, max_tools: int = 6) -> None:
  """One example of each of the first tools: each sensor's panels, in the dataset's
  sensor order; the row's first panel names the tool."""
  import matplotlib  # pylint: disable=g-import-not-at-top
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
  source = builder.as_data_source(split=next(iter(builder.info.splits)))
  names = builder.info.features["tool"].names
  shown = {}
  for i in range(len(source)):
    ex = source[i]
    shown.setdefault(int(ex["tool"]), ex)
    if len(shown) == max_tools:
      break
  specs = [s.spec for s in _sensors(builder.info)]
  columns = sum(2 if s.kind == "rgb_difference" else 1 for s in specs)
  fig, axes = plt.subplots(len(shown), columns, figsize=(2.5 * columns, 2.2 * len(shown)),
                           squeeze=False)
  for row, (tool, ex) in zip(axes, sorted(shown.items())):
    panels = [panel for spec in specs for panel in _panels(spec, ex)]
    for i, (ax, (image, title)) in enumerate(zip(row, panels)):
      title = f"{names[tool]}: {title}" if i == 0 else title
      ax.imshow(image)
      ax.set_title(title, fontsize=8)
      ax.axis("off")
  fig.tight_layout()
  fig.savefig(path, dpi=90)
  plt.close(fig)


def _card(builder, version_dir: str, rel: str, rows: list[dict[str, Any]]) -> str:
  info = builder.info
  builder_card = os.path.join(_BUILDERS, info.name, CARD)
  parts = [open(builder_card).read().rstrip() if os.path.exists(builder_card)
           else f"# {info.name}\n\n{info.description}", "", "## This release", "",
           f"`{info.name}/{info.config_name}` version {info.version}, TFDS directory "
           f"`{rel}`.", "",
           "| split | examples | tools | grasps |", "|---|---|---|---|"]
  for split, s in info.splits.items():
    mine = [r for r in rows if r["split"] == split]
    parts.append(f"| {split} | {s.num_examples} | {len({r['tool'] for r in mine})} | "
                 f"{len({(r['tool'], r['grasp_id']) for r in mine})} |")
  parts += ["", f"Tools ({len(info.features['tool'].names)}): "
            f"{', '.join(info.features['tool'].names)}.", "", "Sensors:"]
  specs = [s.spec for s in _sensors(info)]
  parts += [f"- `{s.name}` {tuple(info.features[s.name].shape)} "
            f"{np.dtype(info.features[s.name].np_dtype).name}: {s.description} "
            f"Unpressed: `{s.reference_key}`." for s in specs]
  stats_path = os.path.join(version_dir, STATS_FILE)
  if os.path.exists(stats_path):
    with open(stats_path) as f:
      stats = json.load(f)
    parts += ["", f"Measured normalisation statistics ({stats.get('split', 'train')} split): "
              + "; ".join(_stats_text(s, stats) for s in specs if f"{s.name}_mean" in stats)
              + "."]
  notes = info.release_notes or {}
  parts += ["", "## Release notes", ""] + [f"- {v}: {n}" for v, n in sorted(notes.items())]
  parts += ["", f"## Examples\n\n![contact sheet]({SHEET})", "",
            f"Files: `{LABELS}` (labels of every example), `croissant.json` (Croissant "
            f"metadata), `{CITATIONS}`, `{CHECKSUMS}` (`sha256sum -c {CHECKSUMS}`).", ""]
  return "\n".join(parts)


def _stats_text(spec: sensors_lib.SensorSpec, stats) -> str:
  """A sensor's measured statistics: a depth sensor's in metres, an RGB sensor's of
  the difference (frame - reference) / 255, per channel."""
  mean, std = stats[f"{spec.name}_mean"], stats[f"{spec.name}_std"]
  if spec.kind == "depth":
    return f"{spec.short_title} mean {mean:.6g} m, std {std:.6g} m"
  return (f"{spec.short_title} difference mean {[round(v, 5) for v in mean]}, std "
          f"{[round(v, 5) for v in std]}")


def write_checksums(release: str) -> None:
  lines = []
  for root, dirs, files in os.walk(release):
    dirs.sort()
    for name in sorted(files):
      rel = os.path.relpath(os.path.join(root, name), release)
      if rel != CHECKSUMS:
        lines.append(f"{sha256(os.path.join(release, rel))}  {rel}")
  with open(os.path.join(release, CHECKSUMS), "w") as f:
    f.write("\n".join(lines) + "\n")


def publish(data_dir: str, release: str) -> str:
  """Writes the release of the dataset under `data_dir` into the new folder
  `release`; returns the TFDS version directory inside it."""
  import tensorflow_datasets as tfds  # pylint: disable=g-import-not-at-top
  source_dir = find_version_dir(data_dir)
  problems = verify_lib.check_dataset(source_dir, full=True)
  if problems:
    raise PublishError(f"{source_dir}: damaged dataset, not published: {'; '.join(problems)}")
  if os.path.exists(release) and os.listdir(release):
    raise PublishError(f"--out {release} exists and is not empty")
  builder = tfds.builder_from_directory(source_dir)
  info = builder.info
  rel = os.path.join(info.name, info.config_name or "", str(info.version))
  version_dir = os.path.normpath(os.path.join(release, rel))
  shutil.copytree(source_dir, version_dir)
  rows = _label_rows(builder)
  _write_labels(os.path.join(release, LABELS), rows)
  _write_sheet(builder, os.path.join(release, SHEET))
  with open(os.path.join(release, CARD), "w") as f:
    f.write(_card(builder, version_dir, os.path.normpath(rel), rows))
  citations = os.path.join(_BUILDERS, info.name, CITATIONS)
  if os.path.exists(citations):
    shutil.copy(citations, os.path.join(release, CITATIONS))
  else:
    with open(os.path.join(release, CITATIONS), "w") as f:
      f.write(info.citation + "\n")
  croissant.write(release, info, rows, LABELS, version_dir, sha256)
  write_checksums(release)
  return version_dir


def _checksum_problems(release: str) -> list[str]:
  path = os.path.join(release, CHECKSUMS)
  if not os.path.isfile(path):
    return [f"missing file {CHECKSUMS} in {release}"]
  listed, problems = set(), []
  with open(path) as f:
    for line in f:
      digest, _, rel = line.rstrip("\n").partition("  ")
      listed.add(rel)
      full = os.path.join(release, rel)
      if not os.path.isfile(full):
        problems.append(f"missing file {rel}")
      elif sha256(full) != digest:
        problems.append(f"checksum mismatch: {rel} (SHA256SUMS says {digest[:12]}..., "
                        f"the file has {sha256(full)[:12]}...)")
  for root, _, files in os.walk(release):
    for name in files:
      rel = os.path.relpath(os.path.join(root, name), release)
      if rel != CHECKSUMS and rel not in listed:
        problems.append(f"unlisted file {rel} (not in {CHECKSUMS})")
  return problems


def verify_release(release: str, num_records: int = 4) -> list[str]:
  """Problems of a release, the first (a missing file, a checksum mismatch)
  first; [] when it is good. Reads records through TFDS and through Croissant."""
  problems = _checksum_problems(release)
  if problems:
    return problems
  import tensorflow_datasets as tfds  # pylint: disable=g-import-not-at-top
  version_dir = find_version_dir(release)
  problems += verify_lib.check_dataset(version_dir, full=True)
  try:
    builder = tfds.builder_from_directory(version_dir)
    info = builder.info
    name = f"{info.name}/{info.config_name}:{info.version}" if info.config_name else \
        f"{info.name}:{info.version}"
    for split in info.splits:
      source = tfds.data_source(name, split=split, data_dir=release)
      for i in range(min(num_records, len(source))):
        source[i]
  except Exception as e:  # pylint: disable=broad-except
    problems.append(f"TFDS cannot read {version_dir}: {type(e).__name__}: {e}")
  with open(os.path.join(release, LABELS), newline="") as f:
    labels = list(csv.DictReader(f))
  problems += croissant.check(os.path.join(release, croissant.FILE), labels, num_records)
  return problems
