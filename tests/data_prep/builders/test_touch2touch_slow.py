"""The touch2touch builder, the slow tier: two builds are identical, and cttp-data
simulate-raw then build."""

from __future__ import annotations

import os

import numpy as np
import pytest

from cttp_jax.data import dataset as dataset_lib
from data_prep import cli
from data_prep import touch2touch_layout as layout
from data_prep.builders.touch2touch import touch2touch_dataset_builder as builder_lib
from tests.data_prep.builders.test_touch2touch import (MAIN_SPLITS, TINY, TINY_SPEC, all_examples,
                                                      build, leftovers, small_tree, write_tree)

pytestmark = pytest.mark.slow


def _flatten(tree, prefix=""):
  out = {}
  for key, value in tree.items():
    if isinstance(value, dict):
      out.update(_flatten(value, f"{prefix}{key}/"))
    else:
      out[prefix + key] = value
  return out


def test_two_builds_are_identical(tmp_path):
  """Two builds, one in-process and one with a 2-process pool, give the same
  examples in the same order and byte-identical files."""
  raw, _ = small_tree(tmp_path)
  write_tree(raw, TINY, [("test_only", "pattern_35", 2)], seed=1)
  a = build(raw, str(tmp_path / "a"), spec=TINY_SPEC, num_workers=1)
  b = build(raw, str(tmp_path / "b"), spec=TINY_SPEC, num_workers=2)
  ex_a, ex_b = all_examples(os.fspath(a.data_path)), all_examples(os.fspath(b.data_path))
  assert ex_a.keys() == ex_b.keys()
  for split in ex_a:
    assert len(ex_a[split]) == len(ex_b[split]) > 0
    for one, two in zip(ex_a[split], ex_b[split]):
      one, two = _flatten(one), _flatten(two)
      assert one.keys() == two.keys()
      for key in one:
        assert np.asarray(one[key]).tobytes() == np.asarray(two[key]).tobytes(), key
  for name in os.listdir(a.data_path):
    if ".array_record" in name:
      assert (a.data_path / name).read_bytes() == (b.data_path / name).read_bytes(), name


def test_cli_simulate_raw_then_build(tmp_path, capsys):
  raw, data_dir = str(tmp_path / "raw"), str(tmp_path / "tfds")
  cli.main(["simulate-raw", "--config", "tiny", "--out", raw, "--tools",
            "pattern_32,pattern_35", "--grasps", "24"])
  assert "--resolution tiny" in capsys.readouterr().out
  with pytest.raises(SystemExit, match="exists and is not an empty directory"):
    cli.main(["simulate-raw", "--config", "tiny", "--out", raw])
  bubble_path = layout.file_path(raw, "bubbles", "pattern_32", 5)
  layout.write_record(bubble_path, {"theta": np.float32(0)})
  with pytest.raises(SystemExit, match="(?s)missing field.*Nothing was written"):
    cli.main(["build", "touch2touch", "--manual-dir", raw, "--data-dir", data_dir,
              "--resolution", "tiny", "--workers", "1"])
  assert not leftovers(data_dir)
  cli.main(["build", "touch2touch", "--manual-dir", raw, "--data-dir", data_dir,
            "--resolution", "tiny", "--workers", "1", "--skip-bad"])
  out = capsys.readouterr().out
  assert "Found 2 tools" in out and "1 unseen: pattern_35" in out
  assert "converted from the manual directory's files; nothing is downloaded" in out
  assert "download" not in out.replace("nothing is downloaded", ""), out  # Not TFDS's line.
  for split in MAIN_SPLITS:
    assert split in out
  assert "Skipped 2 file(s)" in out and builder_lib.SKIP_REPORT in out
  ds = dataset_lib.open_dataset(data_dir)
  assert ds.num_examples("unseen_tools_val") + ds.num_examples("unseen_tools_test") == 48
