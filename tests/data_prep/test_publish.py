"""cttp-data publish + verify on the tiny dataset: a release that verifies,
Croissant metadata with its required fields, and clear failures on a release
with one altered or missing file."""

from __future__ import annotations

import json
import os
import shutil

import pytest

pytest.importorskip("mlcroissant")

from data_prep import cli  # pylint: disable=g-import-not-at-top
from data_prep import croissant
from data_prep import publish

# Croissant 1.0's required properties of a Dataset, a FileObject, a RecordSet and a Field
# (mlcommons.org/croissant/1.0, "Dataset-level information" and "Resources").
DATASET_REQUIRED = ("@context", "@type", "name", "description", "license", "url",
                    "distribution", "recordSet", "conformsTo")
FILE_REQUIRED = ("@type", "@id", "name", "contentUrl", "encodingFormat", "sha256")


@pytest.fixture(scope="module")
def release(tiny_dataset_dir, tmp_path_factory):
  out = str(tmp_path_factory.mktemp("release") / "r")
  cli.main(["publish", "--data-dir", tiny_dataset_dir, "--out", out])
  return out


def test_release_holds_the_dataset_card_checksums_and_croissant(release, tiny_dataset_dir, capsys):
  for name in ("README.md", "CITATIONS.bib", "SHA256SUMS", "croissant.json", "labels.csv",
               "contact_sheet.png"):
    assert os.path.isfile(os.path.join(release, name)), name
  version_dir = publish.find_version_dir(release)
  assert sorted(os.listdir(version_dir)) == sorted(os.listdir(tiny_dataset_dir))  # As built.
  card = open(os.path.join(release, "README.md")).read()
  assert "| unseen_grasps_test |" in card and "Measured normalisation statistics" in card
  assert "## Release notes" in card and "2.0.0:" in card
  with open(os.path.join(release, "croissant.json")) as f:
    meta = json.load(f)
  for key in DATASET_REQUIRED:
    assert key in meta, key
  shards = [d for d in meta["distribution"] if ".array_record-" in d["name"]]
  assert len(shards) == 5  # One per split.
  for entry in meta["distribution"]:
    for key in FILE_REQUIRED:
      assert key in entry, (entry.get("name"), key)
    assert entry["sha256"] == publish.sha256(os.path.join(release, entry["contentUrl"]))
  fields = {f["name"] for f in meta["recordSet"][0]["field"]}
  assert {"split", "index", "tool", "finger", "grasp_id"} <= fields
  cli.main(["verify", release])
  assert "checksums match, TFDS and Croissant read it" in capsys.readouterr().out


def _fails(release, capsys) -> str:
  with pytest.raises(SystemExit) as e:
    cli.main(["verify", release])
  return str(e.value)


def test_verify_names_an_altered_or_missing_file(release, tmp_path, capsys):
  broken = str(tmp_path / "broken")
  shutil.copytree(release, broken)
  shard = next(p for p in sorted(os.listdir(publish.find_version_dir(broken)))
               if ".array_record-" in p)
  shard_path = os.path.join(publish.find_version_dir(broken), shard)
  with open(shard_path, "r+b") as f:
    f.seek(100)
    byte = f.read(1)
    f.seek(100)
    f.write(bytes([byte[0] ^ 0xFF]))
  message = _fails(broken, capsys)
  assert f"checksum mismatch: {os.path.relpath(shard_path, broken)}" in message
  os.remove(os.path.join(broken, "croissant.json"))
  assert "missing file croissant.json" in _fails(broken, capsys)


def test_verify_finds_a_croissant_file_that_does_not_match_the_labels(release, tmp_path):
  broken = str(tmp_path / "schema")
  shutil.copytree(release, broken)
  path = os.path.join(broken, croissant.FILE)
  with open(path) as f:
    meta = json.load(f)
  meta["recordSet"][0]["field"] = meta["recordSet"][0]["field"][:-1]  # Drops a column.
  with open(path, "w") as f:
    json.dump(meta, f)
  os.remove(os.path.join(broken, publish.CHECKSUMS))
  publish.write_checksums(broken)  # Consistent checksums: only the schema is wrong.
  problems = publish.verify_release(broken)
  assert problems and "schema mismatch" in problems[0], problems


def test_publish_refuses_a_non_empty_out(release, tiny_dataset_dir):
  with pytest.raises(SystemExit, match="exists and is not empty"):
    cli.main(["publish", "--data-dir", tiny_dataset_dir, "--out", release])
