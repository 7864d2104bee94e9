"""Planted features' labels for the evaluator tests (test_sensor_pairs, test_sensor_directions):
two fingers per grasp, three tools in turn, a pose linear in a latent the features carry."""

import numpy as np

TOOLS = np.array([3, 5, 8])
W_POSE = np.random.default_rng(0).normal(size=(3, 3)) * [2.0, 1.0, 8.0]


def planted_labels(num_grasps: int, rng: np.random.Generator):
  """(labels, latent, onehot): the split's labels, the pose latent (rng's first draw) and
  the tool's one-hot scaled to 4, one row per frame."""
  grasp_id = np.repeat(np.arange(num_grasps), 2).astype(np.int32)
  tool = TOOLS[grasp_id % 3].astype(np.int32)
  latent = rng.normal(size=(len(tool), 3))
  labels = {"tool": tool, "finger": np.tile([0, 1], num_grasps).astype(np.int32),
            "grasp_id": grasp_id, "pose": (latent @ W_POSE).astype(np.float32)}
  return labels, latent, 4.0 * (tool[:, None] == TOOLS[None])
