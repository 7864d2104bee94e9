"""cttp-export: the PyTorch export loads strictly into a torchvision-layout
ResNet (torchvision itself where it imports) and gives the JAX encoder's
features to 1e-4; the round trip through convert.py gives identical params."""

from __future__ import annotations

import json
import os

import jax
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from cttp_jax import inference  # pylint: disable=g-import-not-at-top
from cttp_jax.cli import export as export_cli
from cttp_jax.configs import tiny
from cttp_jax.models import export as export_lib
from cttp_jax.models import torch_resnet
from cttp_jax.training import state as state_lib

TOL = 1e-4
SIZE = 64
PREPROCESSING = {"version": 1, "image_size": SIZE, "note": "test"}
LAST_NORM_SCALE = (0.1, 0.4)  # Keeps random-weight activations O(1), as in test_convert.
FORMATS = ["torch"] + (["safetensors"] if __import__("importlib").util.find_spec(
    "safetensors") else [])


def _randomise(tree, rng, last_norm: str):
  """Running statistics and BN affine parameters away from their init values;
  each block's last norm (and its projection's) scaled down."""
  def leaf(path, x):
    name = jax.tree_util.keystr(path)
    if "norm" not in name:
      return np.asarray(x)  # Conv and dense kernels keep their init.
    if name.endswith(("'var']", "'scale']")):
      small = name.endswith("'scale']") and (last_norm in name or "proj_norm" in name)
      return rng.uniform(*(LAST_NORM_SCALE if small else (0.5, 1.5)), x.shape).astype(np.float32)
    return rng.normal(0, 0.2, x.shape).astype(np.float32)
  return jax.tree_util.tree_map_with_path(leaf, tree)


def make_encoder(encoder_kwargs, bn_running, seed=0) -> inference.TrainedEncoder:
  """A CTTP model of the given ResNet with random weights and running statistics
  (one set, or one per sensor)."""
  config = tiny.get_config()
  config.data.image_size = SIZE
  config.model.encoder = dict(encoder_kwargs)
  config.model.bn_running = bn_running
  model = state_lib.create_model(config)
  x = np.zeros((1, SIZE, SIZE, 3), np.float32)
  variables = jax.jit(lambda: model.init(jax.random.key(seed, impl="rbg"),
                                         {"bubble": x, "gelslim": x}, train=False))()
  rng = np.random.default_rng(seed)
  last = "norm3" if encoder_kwargs["name"] == "resnet50" else "norm2"
  params = _randomise(variables["params"], rng, last)
  stats = _randomise(variables.get("batch_stats", {}), rng, last)  # None for GroupNorm.
  if bn_running == "per_sensor":
    stats = {s: _randomise(variables["batch_stats"], rng, last) for s in model.sensors}
  return inference.TrainedEncoder(model=model, variables={"params": params, "batch_stats": stats},
                                  config=config, step=7, workdir="/runs/test")


def images(seed=1, n=3):
  return np.random.default_rng(seed).normal(size=(n, SIZE, SIZE, 3)).astype(np.float32)


def assert_trees_equal(a, b):
  assert jax.tree.structure(a) == jax.tree.structure(b)
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def check_export(encoder, path, fmt) -> float:
  """Exports, loads strictly into torch (eval mode), compares both sensors' (h, z)
  with JAX; checks the round trip. Returns the largest difference."""
  meta = export_lib.export(encoder, PREPROCESSING, path, fmt)
  with open(export_lib.json_path(path)) as f:
    assert json.load(f) == meta
  nets = torch_resnet.load_export(path)
  worst = 0.0
  for i, sensor in enumerate(encoder.model.sensors):
    x = images(seed=i)
    h, z = encoder.embed(x, sensor, batch_size=len(x))
    with torch.no_grad():
      th, tz = nets[sensor](torch.from_numpy(x.transpose(0, 3, 1, 2)))
    assert not nets[sensor].training
    for ours, theirs in ((h, th), (z, tz)):
      worst = max(worst, float(np.abs(ours - theirs.numpy()).max()))
  assert worst < TOL, worst
  model, variables, _ = export_lib.to_flax(path)
  assert_trees_equal(variables["params"], encoder.variables["params"])
  assert_trees_equal(variables["batch_stats"], encoder.variables["batch_stats"])
  assert model.bn_running == encoder.model.bn_running
  return worst


def check_round_trip(arch, bn_running, fmt, tmp_path):
  # torchvision's layout at a small width (8): the same keys, fewer channels.
  encoder = make_encoder({"name": arch, "width": 8}, bn_running)
  path = str(tmp_path / f"enc{export_lib.SUFFIX[fmt]}")
  check_export(encoder, path, fmt)
  meta = json.load(open(export_lib.json_path(path)))
  names = meta["sensor_state_dicts"]
  if bn_running == "shared":
    assert names == {"bubble": "shared", "gelslim": "shared"}
  else:
    assert names == {"bubble": "bubble", "gelslim": "gelslim"}
  assert meta["bn_statistics"]["mode"] == bn_running
  assert meta["architecture"]["torchvision_builder"] is None  # width 8 is not torchvision's


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("bn_running", ["shared", "per_sensor"])
@pytest.mark.parametrize("arch", ["resnet18"])  # resnet50: test_export_slow.py.
def test_export_matches_jax_and_round_trips(arch, bn_running, fmt, tmp_path):
  check_round_trip(arch, bn_running, fmt, tmp_path)


def test_tiny_config_stem_exports(tmp_path):
  # The tiny config's 3x3 stride-1 stem and 2 stages: torch_resnet builds it.
  encoder = make_encoder(tiny.get_config().model.encoder, "per_sensor")
  check_export(encoder, str(tmp_path / "tiny.pt"), "torch")


def test_strict_load_rejects_a_missing_key(tmp_path):
  encoder = make_encoder({"name": "resnet18", "width": 8}, "shared")
  path = str(tmp_path / "enc.pt")
  meta = export_lib.export(encoder, PREPROCESSING, path, "torch")
  _, encoders, head = torch_resnet.read_export(path)
  del encoders["shared"]["layer2.0.bn1.running_var"]
  with pytest.raises(RuntimeError, match=r"layer2\.0\.bn1\.running_var"):
    torch_resnet.build(meta, encoders["shared"], head)


def test_export_refuses_what_torchvision_cannot_hold(tmp_path):
  with pytest.raises(export_lib.ExportError, match="GroupNorm"):
    export_lib.export(make_encoder({"name": "resnet18", "width": 8, "norm": "group"}, "shared"),
                      PREPROCESSING, str(tmp_path / "g.pt"))
  with pytest.raises(export_lib.ExportError, match=r"\.safetensors file"):
    export_lib.export(make_encoder({"name": "resnet18", "width": 8}, "shared"), PREPROCESSING,
                      str(tmp_path / "g.pt"), "safetensors")
  junk = tmp_path / "junk.pt"
  torch.save({"a": torch.zeros(1)}, str(junk))
  with pytest.raises(export_lib.ExportError, match="junk.pt"):
    export_lib.read(str(junk))


def test_cli_exports_a_run_and_load_encoder_reads_it(tiny_trained_run, tmp_path, capsys):
  out = str(tmp_path / "encoder.pt")
  export_cli.main(["--run", tiny_trained_run, "--format", "torch", "--out", out])
  assert os.path.exists(export_lib.json_path(out))
  run = inference.load_encoder(tiny_trained_run)
  exported = inference.load_encoder(out)
  assert exported.preprocessing == run.preprocessing
  assert exported.identity()["step"] == run.identity()["step"]
  assert exported.identity()["export"] == os.path.abspath(out)
  x = images(n=2)[:, :16, :16]
  for sensor in ("bubble", "gelslim"):
    np.testing.assert_allclose(exported.encoder.embed(x, sensor)[0], run.encoder.embed(x, sensor)[0],
                               atol=1e-6)
  with pytest.raises(SystemExit):
    export_cli.main(["--run", tiny_trained_run, "--format", "torch", "--out", out])
  assert "--overwrite" in capsys.readouterr().err


def test_both_formats_of_one_run_sit_side_by_side(tiny_trained_run, tmp_path):
  """One sidecar per export file, named from the whole file name (enc.pt.json and
  enc.safetensors.json): the second export needs no --overwrite."""
  for fmt, name in (("torch", "enc.pt"), ("safetensors", "enc.safetensors")):
    export_cli.main(["--run", tiny_trained_run, "--format", fmt, "--out", str(tmp_path / name)])
  assert sorted(os.listdir(tmp_path)) == ["enc.pt", "enc.pt.json", "enc.safetensors",
                                          "enc.safetensors.json"]
  for name in ("enc.pt", "enc.safetensors"):
    assert torch_resnet.read_export(str(tmp_path / name))[0]["format"] == export_lib.FORMAT_NAME
