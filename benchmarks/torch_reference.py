"""A PyTorch reference of the CTTP train step, for side-by-side benchmarks.

The same model as cttp_jax (torchvision-layout ResNet, v1.5 bottlenecks or
basic blocks, optional 3x3 stride-1 stem without max-pool), the same
projection head (no biases), NT-Xent over 2N embeddings and Adam. Written out
here because torchvision cannot be installed beside the local torch wheel.
"""

from __future__ import annotations

import torch
from torch import nn
import torch.nn.functional as F


class BasicBlock(nn.Module):
  expansion = 1

  def __init__(self, cin, width, stride):
    super().__init__()
    self.conv1 = nn.Conv2d(cin, width, 3, stride, 1, bias=False)
    self.bn1 = nn.BatchNorm2d(width)
    self.conv2 = nn.Conv2d(width, width, 3, 1, 1, bias=False)
    self.bn2 = nn.BatchNorm2d(width)
    self.down = None
    if stride != 1 or cin != width:
      self.down = nn.Sequential(nn.Conv2d(cin, width, 1, stride, bias=False), nn.BatchNorm2d(width))

  def forward(self, x):
    y = F.relu(self.bn1(self.conv1(x)))
    y = self.bn2(self.conv2(y))
    return F.relu(y + (x if self.down is None else self.down(x)))


class Bottleneck(nn.Module):
  expansion = 4

  def __init__(self, cin, width, stride):
    super().__init__()
    out = width * 4
    self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
    self.bn1 = nn.BatchNorm2d(width)
    self.conv2 = nn.Conv2d(width, width, 3, stride, 1, bias=False)  # v1.5: stride on the 3x3.
    self.bn2 = nn.BatchNorm2d(width)
    self.conv3 = nn.Conv2d(width, out, 1, bias=False)
    self.bn3 = nn.BatchNorm2d(out)
    self.down = None
    if stride != 1 or cin != out:
      self.down = nn.Sequential(nn.Conv2d(cin, out, 1, stride, bias=False), nn.BatchNorm2d(out))

  def forward(self, x):
    y = F.relu(self.bn1(self.conv1(x)))
    y = F.relu(self.bn2(self.conv2(y)))
    y = self.bn3(self.conv3(y))
    return F.relu(y + (x if self.down is None else self.down(x)))


ARCHS = {"resnet18": (BasicBlock, (2, 2, 2, 2)), "resnet50": (Bottleneck, (3, 4, 6, 3))}


class ResNet(nn.Module):
  def __init__(self, name="resnet50", width=64, small_input_stem=False, stage_sizes=None):
    super().__init__()
    block, sizes = ARCHS[name]
    sizes = stage_sizes or sizes
    if small_input_stem:
      self.stem = nn.Sequential(nn.Conv2d(3, width, 3, 1, 1, bias=False), nn.BatchNorm2d(width),
                                nn.ReLU())
    else:
      self.stem = nn.Sequential(nn.Conv2d(3, width, 7, 2, 3, bias=False), nn.BatchNorm2d(width),
                                nn.ReLU(), nn.MaxPool2d(3, 2, 1))
    layers, cin = [], width
    for i, n in enumerate(sizes):
      for j in range(n):
        w = width * 2**i
        layers.append(block(cin, w, 2 if (j == 0 and i > 0) else 1))
        cin = w * block.expansion
    self.layers = nn.Sequential(*layers)
    self.feature_dim = cin

  def forward(self, x):
    return self.layers(self.stem(x)).mean(dim=(2, 3))


class CTTP(nn.Module):
  def __init__(self, encoder: dict, head_hidden_dim: int, head_out_dim: int):
    super().__init__()
    self.encoder = ResNet(**encoder)
    self.head = nn.Sequential(nn.Linear(self.encoder.feature_dim, head_hidden_dim, bias=False),
                              nn.ReLU(), nn.Linear(head_hidden_dim, head_out_dim, bias=False))

  def forward(self, bubble, gelslim):
    # The encoder is called once per sensor batch, as the authors' code does.
    return self.head(self.encoder(bubble)), self.head(self.encoder(gelslim))


def nt_xent(za, zb, temperature=0.5):
  z = F.normalize(torch.cat([za, zb]), dim=1)
  n = za.shape[0]
  sim = z @ z.t() / temperature
  sim.fill_diagonal_(float("-inf"))
  targets = torch.cat([torch.arange(n, 2 * n), torch.arange(0, n)])
  return F.cross_entropy(sim, targets)


def make_step(model: CTTP, lr: float = 3e-4, bf16: bool = False):
  """One Adam step; bf16=True runs the forward under CPU autocast (bf16 convs
  and matmuls, fp32 parameters), torch's mixed precision on AMX."""
  opt = torch.optim.Adam(model.parameters(), lr=lr)

  def step(bubble, gelslim):
    opt.zero_grad(set_to_none=True)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
      za, zb = model(bubble, gelslim)
    loss = nt_xent(za.float(), zb.float())
    loss.backward()
    opt.step()
    return loss

  return step
