"""The synthetic_touch TFDS builder: splits, contents, clean failure, and the cttp-data
CLI's handling of bad input (the no-TF and TF builds: test_synthetic_touch_slow.py)."""

from __future__ import annotations

import ast
import importlib.util
import json
import os

import numpy as np
import pytest

from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import stats as stats_lib
from data_prep import cli
from data_prep import records
from data_prep import synthetic_examples
from data_prep.builders.synthetic_touch import synthetic_touch_dataset_builder as builder_lib
from data_prep.simulator import presets
from data_prep.simulator import simulate
from data_prep.simulator import tools as tools_lib
from tests import paths

TINY = presets.get_preset("tiny")
SPLIT_NAMES = ("train", "unseen_grasps_val", "unseen_grasps_test", "unseen_tools_val",
               "unseen_tools_test")


def _expected_counts():
  """Examples per split, worked out from the recipe (docs/paper_settings.md §1):
  9 seen tools x 42 grasps = 378, in 3 subsets of 126: int(0.8 * 126) = 100
  train grasps, 26 held out -> 13 val, 13 test. 3 unseen tools x 42 = 126, in
  3 subsets of 42 -> 21 val, 21 test. Two fingers (examples) per grasp."""
  assert TINY.num_grasps == 42
  return {"train": 2 * 3 * 100, "unseen_grasps_val": 2 * 3 * 13, "unseen_grasps_test": 2 * 3 * 13,
          "unseen_tools_val": 2 * 3 * 21, "unseen_tools_test": 2 * 3 * 21}


def _keys(ds, split):
  source = ds.source(split)
  names = ds.tool_names
  return [(names[int(source[i]["tool"])], int(source[i]["finger"]), int(source[i]["grasp_id"]))
          for i in range(len(source))]


def test_split_counts_and_disjointness(tiny_dataset_dir):
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  assert set(ds.splits) == set(SPLIT_NAMES)
  expected = _expected_counts()
  keys = {split: _keys(ds, split) for split in SPLIT_NAMES}
  for split in SPLIT_NAMES:
    assert len(keys[split]) == expected[split], split
    assert len(set(keys[split])) == len(keys[split]), f"duplicates in {split}"
  all_keys = [k for split in SPLIT_NAMES for k in keys[split]]
  assert len(set(all_keys)) == len(all_keys) == 12 * 2 * TINY.num_grasps
  unseen = set(tools_lib.UNSEEN_TOOLS)
  for split in SPLIT_NAMES:
    tools = {k[0] for k in keys[split]}
    assert tools <= unseen if split.startswith("unseen_tools") else not tools & unseen


def assert_stats_match_numpy(written: dict, ds) -> None:
  """The build's cttp_stats.json against numpy over every train example (the
  statistics sample 2,000 evenly spaced ones; these test splits are smaller)."""
  source = ds.source("train")
  assert len(source) <= 2000 and written["num_examples"] == len(source)
  assert (written["version"], written["split"]) == (1, "train")
  examples = [source[i] for i in range(len(source))]
  bubble = np.concatenate([e["bubble"].astype(np.float64).ravel() for e in examples])
  diff = np.concatenate([(e["gelslim"].astype(np.float64) - e["gelslim_ref"]).reshape(-1, 3) / 255
                         for e in examples])
  np.testing.assert_allclose(written["bubble_mean"], bubble.mean(), rtol=1e-6)
  np.testing.assert_allclose(written["bubble_std"], bubble.std(), rtol=1e-6)
  np.testing.assert_allclose(written["gelslim_mean"], diff.mean(0), rtol=1e-6, atol=1e-9)
  np.testing.assert_allclose(written["gelslim_std"], diff.std(0), rtol=1e-6)


def test_build_writes_the_statistics_of_its_train_split(tiny_dataset_dir):
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  with open(os.path.join(ds.directory, stats_lib.STATS_FILE)) as f:
    written = json.load(f)
  assert_stats_match_numpy(written, ds)
  torch_installed = importlib.util.find_spec("torch") is not None
  assert ds.metadata["split_permutation"] == ("torch" if torch_installed else "numpy")
  assert ds.metadata["split_seed"] == 0


def test_data_prep_does_not_import_cttp_jax():
  root = paths.REPO
  offenders = []
  for folder, _, names in os.walk(os.path.join(root, "data_prep")):
    for name in (n for n in names if n.endswith(".py")):
      path = os.path.join(folder, name)
      with open(path) as f:
        tree = ast.parse(f.read(), path)
      for node in ast.walk(tree):
        modules = ([a.name for a in node.names] if isinstance(node, ast.Import)
                   else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
        offenders += [f"{path}: {m}" for m in modules if m.split(".")[0] == "cttp_jax"]
  assert not offenders, offenders


def test_examples_hold_what_the_simulator_rendered(tiny_dataset_dir):
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  source = ds.source("unseen_tools_val")
  for i in (0, len(source) - 1):
    ex = source[i]
    tool, finger, grasp = ds.tool_names[int(ex["tool"])], int(ex["finger"]), int(ex["grasp_id"])
    capture = simulate.render_finger(TINY, tool, grasp, finger)
    np.testing.assert_array_equal(ex["bubble"], capture["imprint"])
    np.testing.assert_array_equal(ex["bubble_ref"], capture["depth_ref"])
    np.testing.assert_array_equal(ex["gelslim"], capture["frame"])  # PNG is lossless.
    np.testing.assert_array_equal(ex["gelslim_ref"], capture["frame_ref"])
    pose = simulate.commanded_pose(TINY, grasp)
    for key, value in pose.items():
      assert float(ex["pose"][key]) == pytest.approx(value, abs=1e-4)
    assert ex["raw_pose"]["bubble_tr_quat"].shape == (7,)
    assert ex["bubble"].dtype == np.float32 and ex["gelslim"].dtype == np.uint8


def test_same_seed_same_examples():
  items = [("pattern_32", "left", 3), ("pattern_05_3_lines_angle_2", "right", 40)]
  a = list(synthetic_examples.generate("tiny", items, num_workers=1))
  b = list(synthetic_examples.generate("tiny", items, num_workers=2))
  for (key_a, ex_a), (key_b, ex_b) in zip(a, b):
    assert key_a == key_b
    assert ex_a["gelslim"] == ex_b["gelslim"]  # Identical PNG bytes.
    assert ex_a["bubble"].tobytes() == ex_b["bubble"].tobytes()


def test_failed_build_leaves_nothing(tmp_path, monkeypatch):
  calls = {"n": 0}
  real = synthetic_examples.make_synthetic_example

  def flaky(preset, item):
    calls["n"] += 1
    if calls["n"] > 50:
      raise RuntimeError("simulated crash mid-build")
    return real(preset, item)

  monkeypatch.setattr(synthetic_examples, "make_synthetic_example", flaky)
  b = builder_lib.Builder(config="tiny", data_dir=str(tmp_path), num_workers=1)
  with pytest.raises(Exception, match="simulated crash"):
    b.download_and_prepare()
  leftovers = [os.path.join(root, d) for root, dirs, _ in os.walk(tmp_path) for d in dirs
               if d.startswith("incomplete") or d == "2.0.0"]
  assert not leftovers, leftovers
  with pytest.raises(dataset_lib.DatasetError, match="No built dataset"):
    dataset_lib.open_dataset(str(tmp_path))


def test_cli_build_says_simulated_not_downloaded(tmp_path, monkeypatch, capsys):
  """`cttp-data build synthetic` says the dataset was simulated, never TFDS's "Downloading
  and preparing" / "downloaded and prepared"; a second build says it reused the first.
  Two grasps per split keep the build to seconds."""
  real = builder_lib.splits_lib.assign_splits
  monkeypatch.setattr(builder_lib.splits_lib, "assign_splits",
                      lambda *a, **k: {s: items[:2] for s, items in real(*a, **k).items()})
  cli.main(["build", "synthetic", "--config", "tiny", "--data-dir", str(tmp_path),
            "--workers", "1"])
  out = capsys.readouterr().out
  where = os.path.join(str(tmp_path), "synthetic_touch", "tiny", "2.0.0")
  assert "download" not in out.replace("nothing is downloaded", ""), out
  lines = out.splitlines()
  assert lines[0] == (f"Building synthetic_touch/tiny 2.0.0 (simulated; nothing is "
                      f"downloaded) in {where} ...")
  assert lines[1] == f"Built synthetic_touch/tiny 2.0.0 (simulated; nothing is downloaded) at {where}"
  assert sum(line.startswith("Built ") for line in lines) == 1
  cli.main(["build", "synthetic", "--config", "tiny", "--data-dir", str(tmp_path)])
  again = capsys.readouterr().out
  assert again.startswith(f"Already built: synthetic_touch/tiny 2.0.0 at {where}; reused"), again
  assert "Built " not in again


def test_build_summary_gives_every_sensors_normalisation(tiny3_dataset_dir, tmp_path, capsys):
  """tiny3's summary names the DIGIT's statistics too (it once gave the Bubble's and the
  GelSlim's only); a dataset already built is checked and reused."""
  import shutil  # pylint: disable=g-import-not-at-top
  version = os.path.join(str(tmp_path), *tiny3_dataset_dir.split(os.sep)[-3:])
  shutil.copytree(tiny3_dataset_dir, version)
  cli.main(["build", "synthetic", "--config", "tiny3", "--data-dir", str(tmp_path)])
  line, = [l for l in capsys.readouterr().out.splitlines() if l.startswith("normalisation")]
  with open(os.path.join(version, stats_lib.STATS_FILE)) as f:
    stats = json.load(f)
  digit = f"digit mean [{', '.join(f'{v:.5f}' for v in stats['digit_mean'])}]"
  assert line.startswith(f"normalisation (train): bubble mean {stats['bubble_mean']:.5f} std ")
  assert "; gelslim mean [" in line and f"; {digit} std [" in line, line


def test_cli_rejects_bad_input(tmp_path, capsys):
  with pytest.raises(SystemExit, match="Unknown simulator config 'huge'"):
    cli.main(["build", "synthetic", "--config", "huge", "--data-dir", str(tmp_path)])
  not_a_dir = tmp_path / "file"
  not_a_dir.write_text("x")
  with pytest.raises(SystemExit, match="is not a directory"):
    cli.main(["build", "synthetic", "--config", "tiny", "--data-dir", str(not_a_dir)])
  with pytest.raises(SystemExit) as e:
    cli.main(["build", "synthetic", "--config", "tiny", "--data-dir", str(tmp_path),
              "--workers", "0"])
  assert e.value.code == 2 and "positive integer" in capsys.readouterr().err
  with pytest.raises(SystemExit, match="Unknown tool 'pattern_99'"):
    cli.main(["show", "--config", "tiny", "--out", str(tmp_path / "s.png"), "--tools",
              "pattern_99"])
  with pytest.raises(SystemExit, match="outside"):
    cli.main(["show", "--config", "tiny", "--out", str(tmp_path / "s.png"), "--grasps", "999"])


def test_cli_show_writes_a_contact_sheet(tmp_path):
  out = tmp_path / "sheet.png"
  cli.main(["show", "--config", "tiny", "--out", str(out), "--tools",
            "pattern_31_rod,pattern_32", "--grasps", "0,30"])
  assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_records_validation_names_file_and_field():
  bubble, gelslim = simulate.simulate_grasp(TINY, "pattern_32", 0)
  spec = records.RecordSpec(bubble_shape=TINY.bubble.grid.shape,
                            gelslim_shape=TINY.gelslim.grid.shape)
  records.validate_record(bubble, spec.bubble_fields(), "b.pt")
  bad = dict(bubble, bubble_imprint=bubble["bubble_imprint"].copy())
  bad["bubble_imprint"][0, 0, 0, 0] = np.nan
  with pytest.raises(records.RecordError, match=r"b\.pt: field 'bubble_imprint' has 1 NaN"):
    records.validate_record(bad, spec.bubble_fields(), "b.pt")
  with pytest.raises(records.RecordError, match=r"g\.pt: missing field\(s\) gelslim_ref"):
    records.validate_record({k: v for k, v in gelslim.items() if k != "gelslim_ref"},
                            spec.gelslim_fields(), "g.pt")
  with pytest.raises(records.RecordError, match="field 'gelslim' has shape"):
    records.validate_record(dict(gelslim, gelslim=gelslim["gelslim"][:, :, :-1]),
                            spec.gelslim_fields(), "g.pt")
  with pytest.raises(records.RecordError, match="field 'theta' disagrees"):
    records.check_pair(bubble, dict(gelslim, theta=np.float32(1.0)), "b.pt", "g.pt", 1e-4)
