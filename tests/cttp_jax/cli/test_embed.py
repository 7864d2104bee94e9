"""Raw-frame embedding: load_encoder(...).embed and cttp-embed give the
evaluation path's features (the built dataset through the training
preprocessing) to float tolerance; bad frames and files get clear errors."""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pytest

from cttp_jax import inference
from cttp_jax.cli import embed as embed_cli
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import frames as frames_lib
from cttp_jax.evaluation import features as features_lib

SPLIT = "unseen_grasps_test"
ROWS = 6  # Whole grasps: both fingers of a grasp are in one split.
TOL = 1e-5


@pytest.fixture(scope="module")
def reference(tiny_trained_run, tiny_dataset_dir):
  """The dataset path's features of the split, and the raw fields of ROWS of
  its rows: both fingers of the first grasps (as a .pt file holds them)."""
  encoder = inference.load_encoder(tiny_trained_run)
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  feats = features_lib.compute_features(encoder.encoder, ds, SPLIT, batch_size=8)
  source = ds.source(SPLIT)
  grasp_of = [(int(source[i]["tool"]), int(source[i]["grasp_id"])) for i in range(len(source))]
  chosen = sorted(set(grasp_of), key=grasp_of.index)[:ROWS // 2]
  keep = [i for i, g in enumerate(grasp_of) if g in chosen]
  assert len(keep) == ROWS
  feats = {s: {k: v[keep] for k, v in d.items()} for s, d in feats.items()}
  return encoder, ds, feats, [source[i] for i in keep]


def test_embed_on_raw_frames_equals_the_dataset_path(reference):
  encoder, _, feats, rows = reference
  gelslim = encoder.embed("gelslim", np.stack([r["gelslim"] for r in rows]),
                          reference=np.stack([r["gelslim_ref"] for r in rows]), batch_size=4)
  bubble = encoder.embed("bubble", np.stack([r["bubble"] for r in rows]))
  for sensor, out in (("gelslim", gelslim), ("bubble", bubble)):
    for key in ("h", "z"):
      assert out[key].shape == feats[sensor][key].shape
      np.testing.assert_allclose(out[key], feats[sensor][key], atol=TOL, rtol=0)
  # Depth frames with their reference give the same as the imprint they imply.
  ref = np.stack([r["bubble_ref"] for r in rows])
  depth = ref - np.stack([r["bubble"] for r in rows])
  np.testing.assert_allclose(encoder.embed("bubble", depth, reference=ref)["h"], bubble["h"],
                             atol=1e-4)


def _write_pt_tree(rows, tool_names, root) -> dict[str, int]:
  """The rows as Touch2Touch .pt records (both fingers of a grasp in one file);
  returns the row index of each `<file>#<finger>` name cttp-embed gives."""
  import torch  # pylint: disable=g-import-not-at-top
  from data_prep import touch2touch_layout as layout  # pylint: disable=g-import-not-at-top
  grasps = {}
  for i, r in enumerate(rows):
    grasps.setdefault((tool_names[int(r["tool"])], int(r["grasp_id"])), {})[int(r["finger"])] = i
  names = {}
  for (tool, grasp), fingers in grasps.items():
    order = [fingers[f] for f in sorted(fingers)]  # Finger 0 (right), then 1 (left).
    chw = lambda key: torch.from_numpy(np.stack([np.moveaxis(rows[i][key], -1, 0) for i in order])
                                       .astype(np.float32))
    g_path = layout.file_path(root, "gelslims", tool, grasp)
    b_path = layout.file_path(root, "bubbles", tool, grasp)
    for path in (g_path, b_path):
      os.makedirs(os.path.dirname(path), exist_ok=True)
    torch.save({"gelslim": chw("gelslim"), "gelslim_ref": chw("gelslim_ref")}, g_path)
    torch.save({"bubble_imprint": torch.from_numpy(np.stack([rows[i]["bubble"][None]
                                                             for i in order]))}, b_path)
    for finger, i in zip(("right", "left"), order):
      names[f"{g_path}#{finger}"] = names[f"{b_path}#{finger}"] = i
  return names


def test_cttp_embed_on_pt_files_equals_the_dataset_path(reference, tiny_trained_run, tmp_path):
  pytest.importorskip("torch")
  encoder, ds, feats, rows = reference
  raw = str(tmp_path / "raw")
  row_of = _write_pt_tree(rows, ds.tool_names, raw)
  for sensor in ("gelslim", "bubble"):
    out = str(tmp_path / f"{sensor}.npz")
    embed_cli.main(["--run", tiny_trained_run, "--sensor", sensor, "--input", raw, "--out", out,
                    "--batch-size", "4"])
    with np.load(out) as data:
      assert str(data["sensor"]) == sensor
      assert json.loads(str(data["identity"]))["step"] == encoder.identity()["step"]
      assert len(data["names"]) == ROWS  # The other sensor's files are passed over.
      for name, h, z in zip(data["names"], data["h"], data["z"]):
        row = row_of[str(name)]
        np.testing.assert_allclose(h, feats[sensor]["h"][row], atol=TOL, rtol=0)
        np.testing.assert_allclose(z, feats[sensor]["z"][row], atol=TOL, rtol=0)


def test_cttp_embed_png_npy_and_skip_bad(reference, tiny_trained_run, tmp_path, capsys):
  encoder, _, feats, rows = reference
  frames = tmp_path / "frames"
  frames.mkdir()
  for i in range(2):
    cv2.imwrite(str(frames / f"f{i}.png"), rows[i]["gelslim"][..., ::-1])
  np.save(tmp_path / "ref.npy", rows[0]["gelslim_ref"])
  # One reference for all frames: rows 0 and 1 share theirs only if equal, so use row 0's for
  # both and compare with embed on the same arrays.
  out = str(tmp_path / "png.npz")
  embed_cli.main(["--run", tiny_trained_run, "--sensor", "gelslim", "--input", str(frames),
                  "--reference", str(tmp_path / "ref.npy"), "--out", out])
  want = encoder.embed("gelslim", np.stack([rows[0]["gelslim"], rows[1]["gelslim"]]),
                       reference=rows[0]["gelslim_ref"])["h"]
  with np.load(out) as data:
    np.testing.assert_allclose(data["h"], want, atol=TOL)
  (frames / "broken.png").write_bytes(b"not a png")
  with pytest.raises(SystemExit):
    embed_cli.main(["--run", tiny_trained_run, "--sensor", "gelslim", "--input", str(frames),
                    "--reference", str(tmp_path / "ref.npy"), "--out", out])
  err = capsys.readouterr().err
  assert "broken.png" in err and "--skip-bad" in err
  embed_cli.main(["--run", tiny_trained_run, "--sensor", "gelslim", "--input", str(frames),
                  "--reference", str(tmp_path / "ref.npy"), "--out", out, "--skip-bad"])
  with np.load(out) as data:
    assert len(data["names"]) == 2
    assert "broken.png" in json.loads(str(data["skipped"]))[0]["file"]
  imprints = tmp_path / "imprints.npy"
  np.save(imprints, np.stack([r["bubble"] for r in rows[:3]]))
  embed_cli.main(["--run", tiny_trained_run, "--sensor", "bubble", "--input", str(imprints),
                  "--out", out])
  with np.load(out) as data:
    np.testing.assert_allclose(data["h"], feats["bubble"]["h"][:3], atol=TOL)
    assert [str(n).rsplit("#", 1)[1] for n in data["names"]] == ["0", "1", "2"]


def test_bad_frames_name_the_argument_and_the_expected_shape(reference):
  encoder, ds, _, rows = reference
  frame, ref = rows[0]["gelslim"], rows[0]["gelslim_ref"]
  h, w = ds.sensor("gelslim").shape
  with pytest.raises(frames_lib.FrameError, match=r"reference: GelSlim frames need"):
    encoder.embed("gelslim", frame)
  with pytest.raises(frames_lib.FrameError, match=rf"frames: shape \(3, {h}, {w}\).*channels first"):
    encoder.embed("gelslim", np.moveaxis(frame, -1, 0), reference=ref)
  with pytest.raises(frames_lib.FrameError, match=r"frames: non-integer.*multiply by 255"):
    encoder.embed("gelslim", frame / 255.0, reference=ref)
  with pytest.raises(frames_lib.FrameError, match=r"reference: 2 reference frames for 3"):
    encoder.embed("gelslim", np.stack([frame] * 3), reference=np.stack([ref] * 2))
  with pytest.raises(frames_lib.FrameError, match=r"sensor: 'tactile'"):
    encoder.embed("tactile", frame, reference=ref)
  with pytest.raises(frames_lib.FrameError, match=r"Millimetres"):
    encoder.embed("bubble", rows[0]["bubble"] * 1e3 + 1.0)
  with pytest.raises(frames_lib.FrameError, match=r"frames: dtype <U1"):
    encoder.embed("bubble", np.array(["a"]))
  with pytest.raises(frames_lib.FrameError, match=r"frames: 1 NaN/inf"):
    bad = rows[0]["bubble"].copy()
    bad[0, 0] = np.nan
    encoder.embed("bubble", bad)


def test_embed_hints_point_the_right_way(reference, tiny_trained_run, tmp_path, capsys):
  """GelSlim PNGs without --reference are told to pass --reference (not --skip-bad);
  a sensor the run lacks is the run's error, said once; Bubble frames given as GelSlim
  get no channels-first hint."""
  encoder, ds, _, rows = reference
  frames = tmp_path / "frames"
  frames.mkdir()
  cv2.imwrite(str(frames / "f0.png"), rows[0]["gelslim"][..., ::-1])
  with pytest.raises(SystemExit):
    embed_cli.main(["--run", tiny_trained_run, "--sensor", "gelslim", "--input", str(frames),
                    "--out", str(tmp_path / "e.npz")])
  err = capsys.readouterr().err
  assert "--reference FILE" in err and "--skip-bad" not in err
  with pytest.raises(SystemExit):
    embed_cli.main(["--run", tiny_trained_run, "--sensor", "digit", "--input", str(frames),
                    "--out", str(tmp_path / "e.npz")])
  err = capsys.readouterr().err.strip().splitlines()[-1]
  assert "--sensor digit: the run was trained on bubble, gelslim" in err and "f0.png" not in err
  bubble_stack = np.stack([rows[0]["bubble"]] * 3)  # (3, H, W): not channels-first RGB.
  with pytest.raises(frames_lib.FrameError) as e:
    encoder.embed("gelslim", bubble_stack, reference=rows[0]["gelslim_ref"])
  assert "channels first" not in str(e.value)
