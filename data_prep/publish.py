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
from data_prep import verify as verify_lib

CHECKSUMS = "SHA256SUMS"
CARD, CITATIONS, LABELS, SHEET = "README.md", "CITATIONS.bib", "labels.csv", "contact_sheet.png"
STATS_FILE = "cttp_stats.json"  # Written beside the shards by the builders (norm_stats.py).
SENSOR_FEATURES = {"bubble": "Soft Bubble imprint (reference depth - depth), float32 metres",
                   "gelslim": "GelSlim RGB frame, uint8 (with gelslim_ref, the unpressed frame)"}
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


def _write_sheet(builder, path: str, max_tools: int = 6) -> None:
  """One example of each of the first tools: Bubble imprint, GelSlim frame and difference."""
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
  fig, axes = plt.subplots(len(shown), 3, figsize=(7.5, 2.2 * len(shown)), squeeze=False)
  for row, (tool, ex) in zip(axes, sorted(shown.items())):
    diff = (ex["gelslim"].astype(np.float32) - ex["gelslim_ref"]) / 255
    for ax, image, title in zip(row, (ex["bubble"] * 1e3, ex["gelslim"],
                                      np.clip(0.5 + 3 * diff, 0, 1)),
                                (f"{names[tool]}: imprint (mm)", "GelSlim", "GelSlim - ref (x3)")):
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
  parts += [f"- `{k}` {tuple(info.features[k].shape)}: {v}" for k, v in SENSOR_FEATURES.items()]
  stats_path = os.path.join(version_dir, STATS_FILE)
  if os.path.exists(stats_path):
    with open(stats_path) as f:
      stats = json.load(f)
    parts += ["", f"Measured normalisation statistics ({stats.get('split', 'train')} split): "
              f"Bubble mean {stats['bubble_mean']:.6g} m, std {stats['bubble_std']:.6g} m; "
              f"GelSlim difference mean {[round(v, 5) for v in stats['gelslim_mean']]}, std "
              f"{[round(v, 5) for v in stats['gelslim_std']]}."]
  notes = info.release_notes or {}
  parts += ["", "## Release notes", ""] + [f"- {v}: {n}" for v, n in sorted(notes.items())]
  parts += ["", f"## Examples\n\n![contact sheet]({SHEET})", "",
            f"Files: `{LABELS}` (labels of every example), `croissant.json` (Croissant "
            f"metadata), `{CITATIONS}`, `{CHECKSUMS}` (`sha256sum -c {CHECKSUMS}`).", ""]
  return "\n".join(parts)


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
