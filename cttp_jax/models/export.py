"""A trained CTTP encoder -> PyTorch (torchvision layout), and back.

    meta = export.export(encoder, preprocessing, "encoder.pt", "torch")
    meta = export.export(encoder, preprocessing, "encoder.safetensors", "safetensors")
    model, variables, meta = export.to_flax("encoder.pt")    # the round trip

An export is one weights file and a JSON beside it (the file's name + `.json`):
  * one ResNet state dict in torchvision's layout (without `fc`) per set of
    BatchNorm running statistics: 'shared' when every sensor is embedded with
    the same weights and statistics, else one per sensor, named by the sensor
    (a run with per-sensor statistics normalises each sensor with its own);
    `sensor_state_dicts` maps each sensor to its state dict's name;
  * the projection head as nn.Sequential(Linear, ReLU, Linear): 0.weight, 2.weight;
  * the JSON: architecture, head, BatchNorm statistics mode, the preprocessing
    (preprocess.describe) and the run's identity.
The .pt file holds {"metadata": JSON text, "encoders": {name: state dict},
"head": state dict}; the .safetensors file the flat keys encoder.<name>.<key>
and head.<key>. The layer mapping is convert.py's, in both directions.
cttp_jax/models/torch_resnet.py builds the PyTorch model from it without JAX.
"""

from __future__ import annotations

import json
import os
from typing import Any, Mapping

import numpy as np

from cttp_jax.models import convert
from cttp_jax.models import resnet as resnet_lib
from cttp_jax.rundir import io_util

FORMATS = ("torch", "safetensors")
SUFFIX = {"torch": ".pt", "safetensors": ".safetensors"}
FORMAT_NAME = "cttp_jax encoder export"
FORMAT_VERSION = 1
SHARED = "shared"


class ExportError(ValueError):
  """An encoder that cannot be exported, or a file that is not an export."""


def architecture(encoder_kwargs: Mapping[str, Any]) -> dict[str, Any]:
  """The ResNet of a model config, as the export JSON records it."""
  kwargs = dict(encoder_kwargs)
  name = kwargs.get("name")
  if name not in resnet_lib.ARCHITECTURES:
    raise ExportError(f"encoder {name!r} is not a ResNet; expected one of "
                      f"{tuple(resnet_lib.ARCHITECTURES)}")
  default_sizes, block = resnet_lib.ARCHITECTURES[name]
  if kwargs.get("norm", "batch") != "batch":
    raise ExportError(f"encoder norm {kwargs['norm']!r}: only BatchNorm ResNets have a "
                      "torchvision layout")
  if block == "bottleneck" and kwargs.get("variant", "v1.5") != "v1.5":
    raise ExportError(f"encoder variant {kwargs['variant']!r}: torchvision's bottleneck is v1.5")
  width = int(kwargs.get("width", 64))
  sizes = [int(n) for n in kwargs.get("stage_sizes", default_sizes)]
  small = bool(kwargs.get("small_input_stem", False))
  standard = width == 64 and tuple(sizes) == tuple(default_sizes) and not small
  return {"name": name, "width": width, "stage_sizes": sizes, "small_input_stem": small,
          "bn_epsilon": float(kwargs.get("norm_epsilon", 1e-5)), "variant": "v1.5",
          "torchvision_builder": f"torchvision.models.{name}" if standard else None}


def _flax_arch_kwargs(arch: Mapping[str, Any]) -> dict[str, Any]:
  return {"width": arch["width"], "stage_sizes": tuple(arch["stage_sizes"]),
          "small_input_stem": arch["small_input_stem"], "norm_epsilon": arch["bn_epsilon"]}


def _head_state(head_params: Mapping[str, Any]) -> dict[str, np.ndarray]:
  out = {}
  for layer, index in (("dense1", 0), ("dense2", 2)):
    out[f"{index}.weight"] = np.ascontiguousarray(np.asarray(head_params[layer]["kernel"],
                                                             np.float32).T)
    if "bias" in head_params[layer]:
      out[f"{index}.bias"] = np.asarray(head_params[layer]["bias"], np.float32)
  return out


def _head_params(state: Mapping[str, np.ndarray]) -> dict[str, Any]:
  out = {}
  for layer, index in (("dense1", 0), ("dense2", 2)):
    out[layer] = {"kernel": np.asarray(state[f"{index}.weight"], np.float32).T}
    if f"{index}.bias" in state:
      out[layer]["bias"] = np.asarray(state[f"{index}.bias"], np.float32)
  return out


def _same_tree(a, b) -> bool:
  import jax  # pylint: disable=g-import-not-at-top
  return (jax.tree.structure(a) == jax.tree.structure(b) and all(
      np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b))))


def state_dicts(encoder) -> tuple[dict[str, dict], dict[str, str], dict[str, np.ndarray], str]:
  """(encoders {name: state dict}, sensor -> name, head state dict, BatchNorm
  statistics mode) of an inference.TrainedEncoder."""
  net = encoder.batch_norm()
  if net is None:
    raise ExportError("the encoder has no BatchNorm (GroupNorm?): torchvision's layout needs it")
  model, params = encoder.model, encoder.variables["params"]
  key = {s: "encoder" if model.share_encoder else f"encoder_{s}" for s in model.sensors}
  trunk = {s: params[key[s]] for s in model.sensors}
  stats = {s: net.sensor_stats[s][key[s]] for s in model.sensors}
  first = model.sensors[0]
  shared = all(_same_tree(trunk[s], trunk[first]) and _same_tree(stats[s], stats[first])
               for s in model.sensors)
  names = {s: SHARED if shared else s for s in model.sensors}
  encoders = {names[s]: convert.flax_to_torchvision(trunk[s], stats[s], encoder.step)
              for s in model.sensors}
  return encoders, names, _head_state(params["head"]), net.mode


def metadata(encoder, preprocessing: Mapping[str, Any], names: Mapping[str, str],
             bn_mode: str) -> dict[str, Any]:
  model = encoder.model
  return {
      "format": FORMAT_NAME, "format_version": FORMAT_VERSION,
      "architecture": architecture(model.encoder),
      "head": {"hidden_dim": model.head_hidden_dim, "out_dim": model.head_out_dim,
               "use_bias": model.head_use_bias},
      "share_encoder": bool(model.share_encoder),
      "sensor_state_dicts": dict(names),
      "bn_statistics": {
          "mode": bn_mode, "state_dicts": SHARED if set(names.values()) == {SHARED} else "per_sensor",
          "use": "eval mode (model.eval()): BatchNorm normalises with these running statistics"},
      "preprocessing": dict(preprocessing),
      "run": encoder.identity(),
  }


def _atomic(path: str, write) -> None:
  # torch.save names the archive after the file: no leading dot.
  io_util.write_atomic(path, write, prefix="tmp_")


def json_path(path: str) -> str:
  """The sidecar of export `path`, named from the whole file name (encoder.pt.json,
  encoder.safetensors.json), so both formats of one run sit side by side."""
  return path + ".json"


def export(encoder, preprocessing: Mapping[str, Any], out: str, fmt: str = "torch",
           overwrite: bool = False) -> dict[str, Any]:
  """Writes `out` and its JSON; returns the JSON's content."""
  if fmt not in FORMATS:
    raise ExportError(f"--format {fmt!r}: expected one of {FORMATS}")
  if not out.endswith(SUFFIX[fmt]):
    raise ExportError(f"--out {out}: a {fmt} export is a {SUFFIX[fmt]} file")
  for path in (out, json_path(out)):
    if os.path.exists(path) and not overwrite:
      raise FileExistsError(f"{path} exists; pass --overwrite to replace it")
  encoders, names, head, bn_mode = state_dicts(encoder)
  meta = metadata(encoder, preprocessing, names, bn_mode)
  text = json.dumps(meta, indent=2, sort_keys=True)
  if fmt == "torch":
    import torch  # pylint: disable=g-import-not-at-top
    tensor = lambda v: torch.from_numpy(np.array(v))  # A writable copy.
    bundle = {"metadata": text, "head": {k: tensor(v) for k, v in head.items()},
              "encoders": {n: {k: tensor(v) for k, v in sd.items()} for n, sd in encoders.items()}}
    _atomic(out, lambda tmp: torch.save(bundle, tmp))
  else:
    from safetensors import numpy as st  # pylint: disable=g-import-not-at-top
    # save_file writes each array's buffer as it lies: C order only.
    flat = {f"head.{k}": np.ascontiguousarray(v) for k, v in head.items()}
    flat.update({f"encoder.{n}.{k}": np.ascontiguousarray(v)
                 for n, sd in encoders.items() for k, v in sd.items()})
    _atomic(out, lambda tmp: st.save_file(flat, tmp, metadata={"cttp_export": text}))
  io_util.write_text_atomic(json_path(out), text + "\n")
  return meta


def _numpy(value) -> np.ndarray:
  return np.asarray(value.detach().cpu().numpy() if hasattr(value, "detach") else value)


def read(path: str) -> tuple[dict, dict[str, dict], dict[str, np.ndarray]]:
  """(metadata, {name: encoder state dict}, head state dict), numpy, of an export.
  A .safetensors export needs no torch."""
  if not os.path.isfile(path):
    raise FileNotFoundError(f"No export at {path}")
  try:
    if path.endswith(".safetensors"):
      from safetensors import numpy as st  # pylint: disable=g-import-not-at-top
      from safetensors import safe_open  # pylint: disable=g-import-not-at-top
      with safe_open(path, "np") as f:
        meta = json.loads(f.metadata()["cttp_export"])
      encoders, head = {}, {}
      for key, value in st.load_file(path).items():
        part, _, rest = key.partition(".")
        if part == "head":
          head[rest] = value
        else:
          name, _, param = rest.partition(".")
          encoders.setdefault(name, {})[param] = value
    else:
      import torch  # pylint: disable=g-import-not-at-top
      bundle = torch.load(path, map_location="cpu", weights_only=True)
      meta = json.loads(bundle["metadata"])
      encoders = {n: {k: _numpy(v) for k, v in sd.items()} for n, sd in bundle["encoders"].items()}
      head = {k: _numpy(v) for k, v in bundle["head"].items()}
  except (KeyError, TypeError, json.JSONDecodeError) as e:
    raise ExportError(f"{path} is not a cttp-export file (no {e})") from e
  except Exception as e:  # pylint: disable=broad-except
    if isinstance(e, ExportError):
      raise
    raise ExportError(f"{path}: cannot read it as an export ({type(e).__name__}: {e})") from e
  if meta.get("format") != FORMAT_NAME:
    raise ExportError(f"{path}: metadata 'format' is {meta.get('format')!r}, not {FORMAT_NAME!r}")
  return meta, encoders, head


def to_flax(path: str):
  """(CTTPModel, variables, metadata) of an export, through convert.py's
  torchvision-to-flax mapping; variables as the model embeds with them."""
  from cttp_jax.models import cttp as cttp_lib  # pylint: disable=g-import-not-at-top
  meta, encoders, head = read(path)
  arch, names = meta["architecture"], meta["sensor_state_dicts"]
  kwargs = _flax_arch_kwargs(arch)
  flax = {n: convert.torchvision_resnet_to_flax(sd, arch["name"], where=f"{path} state dict {n!r}",
                                                **kwargs) for n, sd in encoders.items()}
  sensors = tuple(names)
  share = meta["share_encoder"]
  per_sensor = set(names.values()) != {SHARED}
  model = cttp_lib.CTTPModel(
      encoder={"name": arch["name"], **kwargs}, sensors=sensors, share_encoder=share,
      head_hidden_dim=meta["head"]["hidden_dim"], head_out_dim=meta["head"]["out_dim"],
      head_use_bias=meta["head"]["use_bias"], bn_running="per_sensor" if per_sensor else "shared")
  params = {"head": _head_params(head)}
  if share:
    params["encoder"] = flax[names[sensors[0]]][0]
  else:
    params.update({f"encoder_{s}": flax[names[s]][0] for s in sensors})
  def stats(s):  # The model's batch_stats collection for sensor s.
    return {"encoder" if share else f"encoder_{s}": flax[names[s]][1]}
  if per_sensor:
    batch_stats = {s: stats(s) for s in sensors}
  else:
    batch_stats = {k: v for s in sensors for k, v in stats(s).items()}
  return model, {"params": params, "batch_stats": batch_stats}, meta
