r"""T3 baseline pretraining (docs/paper_settings.md §2): one size, one mode.

  cttp-t3-train --config cttp_jax/configs/t3.py:size=demo,mode=mae \
      --data-dir DATA --workdir runs/t3_demo_mae [--config.train.num_steps=300 ...]

Arguments (`key=value`, comma-separated):
  size:  demo (CPU-sized), tiny (tests: 10 steps in seconds) or paper (the authors'
         ViT-S-like widths at 224 px, for a GPU).
  mode:  mae (masked autoencoding), class (tool classification) or pose
         (in-hand pose regression): the three T3 baselines.
  seed:  initialisation, MAE masks and data order.
  image_size: 0 keeps the size's own (demo 32 as the demo CTTP config, tiny
         32, paper 224); anything else overrides it.

Produces, in the workdir: checkpoints/ (orbax: train state, grain iterator
state, config; rerunning resumes, a different config is refused),
metrics.jsonl and tensorboard/ (loss, loss_<sensor>, grad_norm, acc_<sensor>
for class, pairs_per_s), config.json. The backbone (state.params['backbone'])
is what the baselines evaluate (cttp_jax/training/t3.py's `load_backbone`), and what
`cttp-eval --workdir RUN` evaluates with config.evals (the evaluators of the CTTP
config of the same size: tiny, demo or paper). The class loss
starts at log 12 (zero-initialised head); every mode's loss falls during
training (tests/cttp_jax/models/test_t3_slow.py). size=tiny,image_size=16 (the tiny baselines
preset) runs its 10 steps in about 20 s on 2 CPU cores, most of it start-up and compiling.
"""

import ml_collections

from data_prep import sensors as sensors_lib
from cttp_jax.configs import demo as demo_config
from cttp_jax.configs import loader
from cttp_jax.configs import paper as paper_config
from cttp_jax.configs import tiny as tiny_config

SIZES = ("demo", "tiny", "paper")
MODES = ("mae", "class", "pose")

# Per size: backbone, MAE decoder, image size and training length.
_SIZES = {
    # A small T3 for CPU: one stem block per sensor and a 3-block trunk. Its
    # image size follows the demo CTTP config, so both see the same inputs.
    "demo": dict(model=dict(patch_size=8, embed_dim=64, num_heads=4, encoder_depth=1,
                            trunk_depth=3, mlp_ratio=4.0),
                 decoder=dict(decoder_dim=64, decoder_depth=2, decoder_heads=4),
                 image_size=demo_config.get_config().data.image_size,
                 train=dict(num_steps=600, global_batch_size=64, log_every_steps=50,
                            checkpoint_every_steps=200)),
    # CPU/test size: 32 px, patch 8 (16 patches), one block per part.
    "tiny": dict(model=dict(patch_size=8, embed_dim=32, num_heads=2, encoder_depth=1,
                            trunk_depth=1, mlp_ratio=4.0),
                 decoder=dict(decoder_dim=32, decoder_depth=1, decoder_heads=2),
                 image_size=32,
                 train=dict(num_steps=10, global_batch_size=16, log_every_steps=5,
                            checkpoint_every_steps=5)),
    # The authors' T3 settings (docs/paper_settings.md §2): ViT-S-like widths at 224 px.
    "paper": dict(model=dict(patch_size=16, embed_dim=384, num_heads=6, encoder_depth=3,
                             trunk_depth=9, mlp_ratio=4.0),
                  decoder=dict(decoder_dim=512, decoder_depth=8, decoder_heads=16),
                  image_size=224,
                  train=dict(num_steps=30_000, global_batch_size=128, log_every_steps=100,
                             checkpoint_every_steps=2000)),
}


_CTTP_CONFIGS = {"demo": demo_config, "tiny": tiny_config, "paper": paper_config}


def get_config(arg=None):
  arg = loader.parse_arg(arg, size="demo", mode="mae", seed=42, image_size=0)
  if arg.size not in SIZES:
    raise loader.ConfigError(f"config argument size={arg.size!r}: expected one of {SIZES}")
  if arg.mode not in MODES:
    raise loader.ConfigError(f"config argument mode={arg.mode!r}: expected one of {MODES}")
  size = _SIZES[arg.size]
  c = ml_collections.ConfigDict()
  c.seed = arg.seed
  c.rng_impl = "rbg"  # Threefry init of a transformer compiles very slowly on CPU.

  c.model = ml_collections.ConfigDict(dict(size["model"], posemb="sincos2d",
                                           sensors=sensors_lib.TOUCH2TOUCH))

  c.pretraining = ml_collections.ConfigDict(dict(size["decoder"]))
  c.pretraining.mode = arg.mode
  c.pretraining.mask_ratio = 0.4  # MAE masking ratio of T3.
  c.pretraining.share_decoder = False  # One MAE decoder per sensor, as T3.
  c.pretraining.num_classes = 12  # The Touch2Touch tools; checked against the dataset.
  c.pretraining.pose_hidden_dims = (256, 256)

  # MAE's and T3's AdamW: lr 1.5e-4 (unscaled by batch/256), betas (0.9, 0.95),
  # weight decay 0.05 on kernels only, cosine decay.
  c.optim = ml_collections.ConfigDict()
  c.optim.learning_rate = 1.5e-4
  c.optim.weight_decay = 0.05
  c.optim.schedule = "cosine"
  c.optim.warmup_steps = 0
  c.optim.b2 = 0.95
  c.optim.decay_kernels_only = True

  c.train = ml_collections.ConfigDict(dict(size["train"]))
  c.train.keep_checkpoints = 2

  c.data = ml_collections.ConfigDict()
  c.data.dir = ""  # Set with --data-dir (a built TFDS dataset directory).
  c.data.train_split = "train"
  c.data.image_size = arg.image_size or size["image_size"]
  c.data.augment = False
  c.data.cache = True
  c.data.num_threads = 1 if arg.size == "tiny" else 2
  c.data.prefetch = 4
  # What cttp-eval runs on the backbone: the evaluators of the CTTP config of this size.
  cttp = _CTTP_CONFIGS[arg.size].get_config()
  c.eval_batch_size = cttp.eval_batch_size
  c.evals = cttp.evals
  return c


def known_fields() -> dict:
  """Every field a T3 config may have (cttp-t3-train checks config files against it)."""
  return get_config().to_dict()
