r"""Tiny: a seconds-long CTTP run for tests and smoke checks.

  cttp-data build synthetic --config tiny --data-dir data_tiny
  cttp-train --config cttp_jax/configs/tiny.py --data-dir data_tiny --workdir runs/tiny
  cttp-train --config cttp_jax/configs/tiny.py:batch_size=32,num_examples=594 ...

Arguments (cttp_jax/configs/common.py): batch_size (16), seed (42),
num_examples (0: 320 pairs, 20 steps).
Expected: a 2-stage ResNet of width 4 at 16x16 runs 20 steps in well under a
minute on CPU; the loss falls below log(2N - 1). Not meant to learn much.
"""

from cttp_jax.configs import common


def get_config(arg=None):
  arg = common.parse_run_arg(arg, batch_size=16)
  c = common.base_config()
  c.seed = arg.seed
  c.data.image_size = 16
  c.data.num_threads = 1
  c.model.encoder = {"name": "resnet18", "width": 4, "small_input_stem": True,
                     "stage_sizes": (1, 1)}
  c.model.head_hidden_dim = 16
  c.model.head_out_dim = 8
  c.train.global_batch_size = arg.batch_size
  c.train.num_epochs = 0
  c.train.num_examples = 320  # 20 steps.
  c.train.log_every_steps = 5
  c.train.checkpoint_every_steps = 5
  c.eval_batch_size = 32
  c.evals = common.evals_config(probe_epochs=5, pose_epochs=5, gallery_size=32,
                                tsne_max_points=150, paper_batch_size=8, paper_train_rows=200)
  return common.train_on_examples(c, arg.num_examples)
