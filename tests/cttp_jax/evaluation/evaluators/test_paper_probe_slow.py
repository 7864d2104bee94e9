"""The paper's probe protocol on a tiny run (the slow tier)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow


def test_paper_protocol_on_a_tiny_run_measures_its_unseen_tools_leak(tiny_dataset_dir):
  """End to end on the tiny dataset's features (raw pixels as the encoder): every
  unseen-tools test row's grasp is among the probe's training rows (through its other
  finger), the grasp-clean cut has none, and the protocol's figures are in [0, 100]."""
  from cttp_jax.configs import tiny  # pylint: disable=g-import-not-at-top
  from cttp_jax.data import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.evaluation import registry  # pylint: disable=g-import-not-at-top

  class Pixels:
    image_size = 16

    def identity(self):
      return {"name": "pixels"}

    def embed(self, images, sensor, batch_size):
      del sensor, batch_size
      flat = images.reshape(len(images), -1)
      return flat, flat[:, :8]

  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  evals = registry.select(tiny.get_config().evals, ("paper_probe",))
  found = registry.run_evals(Pixels(), ds, evals, batch_size=32)["paper_classification"]
  assert found["unseen_tools"]["leaked_test_share"] == 1.0
  assert found["unseen_grasps"]["train_rows"] == {"bubble": 200, "gelslim": 200}
  for setting in ("unseen_grasps", "unseen_tools", "unseen_tools_grasp_clean"):
    for kind in ("within", "across"):
      assert 0.0 <= found[setting][kind] <= 1.0
  summary = registry.summarise({"paper_classification": found})
  assert summary["paper/unseen_tools/leaked_test_share"] == 100.0
  with pytest.raises(ValueError, match="not among its rows"):
    registry.run_evals(Pixels(), ds, evals, batch_size=32,
                       split_map={"unseen_grasps_test": "unseen_grasps_val"})
