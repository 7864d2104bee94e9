r"""Paper: the authors' CTTP settings (docs/paper_settings.md §2), for a GPU.

  cttp-data build synthetic --config full --data-dir data    # or the real data
  cttp-train --config cttp_jax/configs/paper.py --data-dir data --workdir runs/paper
  cttp-train --config cttp_jax/configs/paper.py:batch_size=256 ...

Arguments (cttp_jax/configs/common.py): batch_size (128), seed (42),
num_examples (0: 100 epochs).
One ResNet-50 shared by both sensors, BatchNorm statistics per sensor batch,
projection 2048 -> 2048 -> 64 without biases, NT-Xent at temperature 0.5,
Adam 3e-4 (no weight decay), batch 128, 100 epochs, seed 42, inputs at 224,
no augmentation, random initialisation.
Expected (the authors, real data): unseen-grasp classification 93% within
and 85% across sensors with a linear probe on h.
"""

from cttp_jax.configs import common


def get_config(arg=None):
  arg = common.parse_run_arg(arg, batch_size=128)
  c = common.base_config()  # The base config is the paper's setting.
  c.seed = arg.seed
  c.data.image_size = 224
  # The train split at 224 is 23 GB as float32 with the Bubble's 3 channels;
  # one Bubble channel and float16 make it 7.8 GB (docs/performance.md).
  c.data.cache_dtype = "float16"
  c.model.encoder = {"name": "resnet50", "width": 64}
  c.train.global_batch_size = arg.batch_size
  c.train.num_epochs = 100
  c.train.log_every_steps = 50
  c.train.checkpoint_every_steps = 1000
  return common.train_on_examples(c, arg.num_examples)
