r"""Reference: the CPU scale at which CTTP is studied (docs/reports/scaling/report.md).

  cttp-data build synthetic --config large --data-dir data_large
  cttp-train --config cttp_jax/configs/reference.py --data-dir data_large --workdir runs/ref
  cttp-train --config cttp_jax/configs/reference.py:batch_size=256,seed=43,epochs=40 ...

Arguments: batch_size (128), seed (42), num_examples (0: `epochs` passes over the
train split) as every config (cttp_jax/configs/common.py), and the scaling
study's axes: image_size (32), width (16: the ResNet-18's first stage),
epochs (10) and learning_rate (3e-4, the authors').
Expected: on the `large` simulated dataset (4,836 train pairs) a run of
10 epochs at batch 128 (370 steps) takes about 4 minutes on 2 cores;
docs/reports/scaling/report.md has the measured figures and learning curves of every axis.
"""

from cttp_jax.configs import common


def get_config(arg=None):
  arg = common.parse_run_arg(arg, batch_size=128, image_size=32, width=16, epochs=10,
                             learning_rate=3e-4)
  c = common.base_config()
  c.seed = arg.seed
  c.data.image_size = arg.image_size
  c.model.encoder = {"name": "resnet18", "width": arg.width, "small_input_stem": True}
  c.model.head_hidden_dim = 256
  c.optim.learning_rate = arg.learning_rate
  c.train.global_batch_size = arg.batch_size
  c.train.num_epochs = arg.epochs
  c.train.log_every_steps = 25
  c.train.checkpoint_every_steps = 200
  # The demo's probe (its docstring): the authors' step count on a smaller split.
  c.evals = common.evals_config(probe_learning_rate=3e-3, probe_epochs=100, pose_epochs=100)
  # Learning curves on validation grasps: kNN within/across, retrieval, sensor mixing.
  c.train_evals.names = ("knn", "retrieval", "alignment")
  # Evenly spaced; 12 points cost 14% of the training time at batch 128, so 8 (docs/reports/scaling/report.md).
  c.train_evals.num_points = 8
  return common.train_on_examples(c, arg.num_examples)
