r"""Tiny: a seconds-long CTTP run for tests and smoke checks.

  cttp-data build synthetic --config tiny --data-dir data_tiny
  cttp-train --config cttp_jax/configs/tiny.py --data-dir data_tiny --workdir runs/tiny

Expected: a 2-stage ResNet of width 4 at 16x16 runs 20 steps in well under a
minute on CPU; the loss falls below log(2N - 1). Not meant to learn much.
"""

from cttp_jax.configs import common


def get_config():
  c = common.base_config()
  c.data.image_size = 16
  c.data.num_threads = 1
  c.model.encoder = {"name": "resnet18", "width": 4, "small_input_stem": True,
                     "stage_sizes": (1, 1)}
  c.model.head_hidden_dim = 16
  c.model.head_out_dim = 8
  c.train.global_batch_size = 16
  c.train.num_epochs = 0
  c.train.num_examples = 320  # 20 steps.
  c.train.log_every_steps = 5
  c.train.checkpoint_every_steps = 5
  c.eval.gallery_size = 32
  c.eval.batch_size = 32
  c.eval.probe.epochs = 5
  c.eval.pose.epochs = 5
  c.eval.tsne_max_points = 150
  return c
