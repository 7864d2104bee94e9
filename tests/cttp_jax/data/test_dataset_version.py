"""Dataset versions: 2.0.0 (grasp-level splits) in both builders, where a built
dataset shows it, and the warning that opening an older build prints."""

from __future__ import annotations

import json
import os
import shutil
import warnings

import pytest

from cttp_jax.data import dataset as dataset_lib
from data_prep.builders.synthetic_touch import synthetic_touch_dataset_builder as synthetic
from data_prep.builders.touch2touch import touch2touch_dataset_builder as touch2touch


@pytest.mark.parametrize("builder", [synthetic.Builder, touch2touch.Builder])
def test_builders_are_at_the_version_the_reader_expects(builder):
  assert str(builder.VERSION) == "2.0.0"
  assert dataset_lib.CURRENT_VERSIONS[builder.name] == str(builder.VERSION)
  assert "splits: grasp-level" in builder.RELEASE_NOTES["2.0.0"]


def test_a_built_dataset_shows_its_version(tiny_dataset_dir):
  assert os.path.basename(tiny_dataset_dir) == "2.0.0"
  with open(os.path.join(tiny_dataset_dir, "dataset_info.json")) as f:
    info = json.load(f)
  assert info["version"] == "2.0.0"
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  assert ds.metadata["splits"] == "grasp-level"


def _old_copy(tiny_dataset_dir: str, data_dir) -> str:
  """The tiny dataset relabelled as a 1.0.0 build in data_dir."""
  old = os.path.join(data_dir, "synthetic_touch", "tiny", "1.0.0")
  shutil.copytree(tiny_dataset_dir, old)
  path = os.path.join(old, "dataset_info.json")
  with open(path) as f:
    info = json.load(f)
  info["version"] = "1.0.0"
  with open(path, "w") as f:
    json.dump(info, f)
  return old


def test_opening_an_older_build_warns_and_says_how_to_rebuild(tiny_dataset_dir, tmp_path):
  data_dir = tmp_path / "data"
  old = _old_copy(tiny_dataset_dir, data_dir)
  with pytest.warns(dataset_lib.OutdatedDatasetWarning) as record:
    ds = dataset_lib.open_dataset(old)
  assert ds.directory == old
  [message] = [str(w.message) for w in record
               if issubclass(w.category, dataset_lib.OutdatedDatasetWarning)]
  assert "version 1.0.0 is older than the current version 2.0.0" in message
  assert f"cttp-data build synthetic --config tiny --data-dir {data_dir}" in message
  # After the rebuild, the data dir holds both versions and the newest is opened.
  shutil.copytree(tiny_dataset_dir, os.path.join(data_dir, "synthetic_touch", "tiny", "2.0.0"))
  with warnings.catch_warnings():
    warnings.simplefilter("error", dataset_lib.OutdatedDatasetWarning)
    ds = dataset_lib.open_dataset(str(data_dir))
  assert os.path.basename(ds.directory) == "2.0.0"


def test_several_different_datasets_still_need_a_choice(tiny_dataset_dir, tmp_path):
  for config in ("tiny", "demo"):
    shutil.copytree(tiny_dataset_dir, tmp_path / "synthetic_touch" / config / "2.0.0")
  with pytest.raises(dataset_lib.DatasetError, match="Several datasets"):
    dataset_lib.open_dataset(str(tmp_path))
