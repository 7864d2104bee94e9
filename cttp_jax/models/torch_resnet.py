"""A CTTP export in PyTorch, without JAX: torchvision's ResNet layout and the head.

    from cttp_jax.models import torch_resnet              # or copy this one file
    nets = torch_resnet.load_export("encoder.pt")          # {sensor: CTTPEncoder}
    h, z = nets["gelslim"](x)                              # x: NCHW, preprocessed

The module and parameter names are torchvision's (conv1, bn1, layer1.0.conv1,
layer1.0.downsample.0, ...), so an export of a standard ResNet-18/50 also
loads with `load_state_dict(strict=True)` into `torchvision.models.resnet18`
or `resnet50` whose `fc` is `torch.nn.Identity()`. This copy serves where
torchvision is not installed, and for the shapes torchvision cannot build
(another width or number of stages, the 3x3 stride-1 stem of small inputs).
Only torch is imported; the export's JSON (cttp_jax/models/export.py) says
how to preprocess the input.
"""

from __future__ import annotations

import json
import os
from typing import Any, Mapping, Sequence

import torch
from torch import nn

ARCHITECTURES = {"resnet18": ("basic", (2, 2, 2, 2)), "resnet34": ("basic", (3, 4, 6, 3)),
                 "resnet50": ("bottleneck", (3, 4, 6, 3))}


class BasicBlock(nn.Module):
  expansion = 1

  def __init__(self, cin: int, width: int, stride: int, eps: float):
    super().__init__()
    self.conv1 = nn.Conv2d(cin, width, 3, stride, 1, bias=False)
    self.bn1 = nn.BatchNorm2d(width, eps=eps)
    self.relu = nn.ReLU(inplace=True)
    self.conv2 = nn.Conv2d(width, width, 3, 1, 1, bias=False)
    self.bn2 = nn.BatchNorm2d(width, eps=eps)
    self.downsample = _downsample(cin, width, stride, eps)

  def forward(self, x):
    y = self.relu(self.bn1(self.conv1(x)))
    y = self.bn2(self.conv2(y))
    return self.relu(y + (x if self.downsample is None else self.downsample(x)))


class Bottleneck(nn.Module):
  """v1.5: the stride is on the 3x3 conv, as in torchvision."""
  expansion = 4

  def __init__(self, cin: int, width: int, stride: int, eps: float):
    super().__init__()
    self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
    self.bn1 = nn.BatchNorm2d(width, eps=eps)
    self.conv2 = nn.Conv2d(width, width, 3, stride, 1, bias=False)
    self.bn2 = nn.BatchNorm2d(width, eps=eps)
    self.conv3 = nn.Conv2d(width, 4 * width, 1, bias=False)
    self.bn3 = nn.BatchNorm2d(4 * width, eps=eps)
    self.relu = nn.ReLU(inplace=True)
    self.downsample = _downsample(cin, 4 * width, stride, eps)

  def forward(self, x):
    y = self.relu(self.bn1(self.conv1(x)))
    y = self.relu(self.bn2(self.conv2(y)))
    y = self.bn3(self.conv3(y))
    return self.relu(y + (x if self.downsample is None else self.downsample(x)))


def _downsample(cin: int, cout: int, stride: int, eps: float):
  if stride == 1 and cin == cout:
    return None
  return nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout, eps=eps))


class ResNet(nn.Module):
  """torchvision's ResNet trunk (fc = Identity): NCHW images -> pooled h."""

  def __init__(self, architecture: str = "resnet50", width: int = 64,
               stage_sizes: Sequence[int] | None = None, small_input_stem: bool = False,
               eps: float = 1e-5):
    super().__init__()
    if architecture not in ARCHITECTURES:
      raise ValueError(f"Unknown architecture {architecture!r}; expected one of "
                       f"{tuple(ARCHITECTURES)}")
    kind, default_sizes = ARCHITECTURES[architecture]
    block = BasicBlock if kind == "basic" else Bottleneck
    if small_input_stem:
      self.conv1 = nn.Conv2d(3, width, 3, 1, 1, bias=False)
      self.maxpool = nn.Identity()
    else:
      self.conv1 = nn.Conv2d(3, width, 7, 2, 3, bias=False)
      self.maxpool = nn.MaxPool2d(3, 2, 1)
    self.bn1 = nn.BatchNorm2d(width, eps=eps)
    self.relu = nn.ReLU(inplace=True)
    cin = width
    for i, n in enumerate(stage_sizes or default_sizes):
      blocks = []
      for j in range(n):
        blocks.append(block(cin, width * 2**i, 2 if i > 0 and j == 0 else 1, eps))
        cin = width * 2**i * block.expansion
      self.add_module(f"layer{i + 1}", nn.Sequential(*blocks))
    self.num_stages = len(stage_sizes or default_sizes)
    self.feature_dim = cin
    self.avgpool = nn.AdaptiveAvgPool2d(1)
    self.fc = nn.Identity()

  def forward(self, x):
    x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
    for i in range(self.num_stages):
      x = getattr(self, f"layer{i + 1}")(x)
    return self.fc(torch.flatten(self.avgpool(x), 1))


def projection_head(in_dim: int, hidden_dim: int, out_dim: int, bias: bool = False) -> nn.Module:
  """h -> z: Linear, ReLU, Linear (state-dict keys 0.weight, 2.weight)."""
  return nn.Sequential(nn.Linear(in_dim, hidden_dim, bias=bias), nn.ReLU(),
                       nn.Linear(hidden_dim, out_dim, bias=bias))


class CTTPEncoder(nn.Module):
  """One sensor's encoder and the shared head: x -> (h, z)."""

  def __init__(self, resnet: ResNet, head: nn.Module):
    super().__init__()
    self.resnet, self.head = resnet, head

  def forward(self, x):
    h = self.resnet(x)
    return h, self.head(h)


def build(metadata: Mapping[str, Any], encoder_state: Mapping[str, torch.Tensor],
          head_state: Mapping[str, torch.Tensor]) -> CTTPEncoder:
  """A CTTPEncoder from an export's JSON and two state dicts, loaded strictly, in eval mode."""
  arch, head = metadata["architecture"], metadata["head"]
  resnet = ResNet(arch["name"], arch["width"], arch["stage_sizes"], arch["small_input_stem"],
                  arch["bn_epsilon"])
  resnet.load_state_dict(encoder_state, strict=True)
  proj = projection_head(resnet.feature_dim, head["hidden_dim"], head["out_dim"],
                         head["use_bias"])
  proj.load_state_dict(head_state, strict=True)
  return CTTPEncoder(resnet, proj).eval()


def read_export(path: str) -> tuple[dict, dict[str, dict], dict]:
  """(metadata, {state-dict name: encoder state dict}, head state dict) of a
  .pt or .safetensors export."""
  if path.endswith(".safetensors"):
    from safetensors.torch import load_file  # pylint: disable=g-import-not-at-top
    flat = load_file(path)
    sidecar = path + ".json"  # Exports before the whole-name sidecar: <stem>.json.
    if not os.path.exists(sidecar):
      sidecar = os.path.splitext(path)[0] + ".json"
    with open(sidecar) as f:
      metadata = json.load(f)
    encoders: dict[str, dict] = {}
    head = {}
    for key, value in flat.items():
      part, _, rest = key.partition(".")
      if part == "head":
        head[rest] = value
      else:
        name, _, param = rest.partition(".")
        encoders.setdefault(name, {})[param] = value
    return metadata, encoders, head
  bundle = torch.load(path, map_location="cpu", weights_only=True)
  return json.loads(bundle["metadata"]), bundle["encoders"], bundle["head"]


def load_export(path: str) -> dict[str, CTTPEncoder]:
  """sensor -> its CTTPEncoder (eval mode) from an export written by cttp-export."""
  metadata, encoders, head = read_export(path)
  return {sensor: build(metadata, encoders[name], head)
          for sensor, name in metadata["sensor_state_dicts"].items()}
