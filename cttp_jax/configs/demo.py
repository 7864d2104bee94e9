r"""Demo: a small CTTP on the simulated demo dataset, minutes on a 2-core CPU.

  cttp-data build synthetic --config demo --data-dir data
  cttp-train --config cttp_jax/configs/demo.py --data-dir data --workdir runs/demo
  cttp-train --config cttp_jax/configs/demo.py:batch_size=256,seed=43,num_examples=11880 ...

Arguments (cttp_jax/configs/common.py): batch_size (64), seed (42),
num_examples (0: 20 epochs). The batch-size sweep runs this config at each
batch size on 10 epochs' worth of examples.
Expected: ResNet-18 (width 16, 3x3 stem) at 32x32, batch 64 for 20 epochs
(~370 steps, a few minutes on 2 cores). The final cross-sensor retrieval on
unseen_grasps_test (gallery 128) is far above chance (1/128); see
docs/training.md for measured figures.
"""

from cttp_jax.configs import common


def get_config(arg=None):
  arg = common.parse_run_arg(arg, batch_size=64)
  c = common.base_config()
  c.seed = arg.seed
  c.data.image_size = 32
  c.model.encoder = {"name": "resnet18", "width": 16, "small_input_stem": True}
  c.model.head_hidden_dim = 256
  c.train.global_batch_size = arg.batch_size
  c.train.num_epochs = 20
  c.train.log_every_steps = 20
  c.train.checkpoint_every_steps = 100
  # The authors' probe (Adam 3e-4, 20 epochs of batch 256 over the first 5,000 train
  # rows, the last partial batch dropped) takes 380 steps (evaluators/paper_probe.py).
  # On the 1,206 demo train rows the demo's probe takes 300 epochs of 5 batches, 1,500
  # steps at 3e-3: set when the authors' probe was read as 20 epochs of their whole
  # split (~1,500 steps), and kept because it converges on the small split.
  c.evals = common.evals_config(probe_learning_rate=3e-3, probe_epochs=300, pose_epochs=300)
  return common.train_on_examples(c, arg.num_examples)
