"""cttp-export, the slow tier: ResNet-50 round trips, and full-size exports loaded into
torchvision's layout (torchvision itself where it imports)."""

from __future__ import annotations

import numpy as np
import pytest

from cttp_jax.models import torch_resnet
from tests.cttp_jax.models.test_export import (FORMATS, TOL, check_export, check_round_trip, images,
                                              make_encoder, torch)

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("bn_running", ["shared", "per_sensor"])
@pytest.mark.parametrize("arch", ["resnet50"])
def test_export_matches_jax_and_round_trips(arch, bn_running, fmt, tmp_path):
  check_round_trip(arch, bn_running, fmt, tmp_path)


def _torchvision():
  try:
    import torchvision  # pylint: disable=g-import-not-at-top
    return torchvision
  except Exception:  # pylint: disable=broad-except
    return None  # Not installed, or a build that does not match this torch.


@pytest.mark.parametrize("arch", ["resnet18", "resnet50"])
def test_full_size_export_loads_into_torchvision_layout(arch, tmp_path):
  encoder = make_encoder({"name": arch}, "per_sensor")
  path = str(tmp_path / "full.pt")
  check_export(encoder, path, "torch")
  meta, encoders, _ = torch_resnet.read_export(path)
  assert meta["architecture"]["torchvision_builder"] == f"torchvision.models.{arch}"
  tv = _torchvision()
  if tv is not None:  # torchvision itself, with fc replaced as the docs say.
    net = getattr(tv.models, arch)()
    net.fc = torch.nn.Identity()
    net.load_state_dict(encoders["gelslim"], strict=True)
    x = images()
    h, _ = encoder.embed(x, "gelslim", batch_size=len(x))
    with torch.no_grad():
      got = net.eval()(torch.from_numpy(x.transpose(0, 3, 1, 2))).numpy()
    assert np.abs(got - h).max() < TOL
