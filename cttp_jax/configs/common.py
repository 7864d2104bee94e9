"""Fields shared by every CTTP pretraining config, and the arguments they all take.

Each config file's `get_config(arg)` reads `arg` with `loader.parse_arg`:
  batch_size    the global batch (default: the config's own);
  seed          parameter init and data order (default 42);
  num_examples  train on this many pairs whatever the batch size, as a
                batch-size sweep does; 0 keeps the config's own length. When
                set, the log and checkpoint rhythm follows the number of steps.
"""

import ml_collections

from data_prep import sensors as sensors_lib
from cttp_jax.configs import loader


# The identity levers' settings when off (the paper's): every run made before them had these.
SAMPLER_DEFAULTS = {"name": "random", "group_size": 8, "mix": 0.0, "bin_y_mm": 1.0,
                    "bin_z_mm": 1.0, "bin_theta_deg": 1.0, "batch_block": 0}
VIEW_AUGMENT_DEFAULTS = {"shift": 0.0, "rotate_deg": 0.0, "scale": 0.0}
# Pose-conditioned negatives as the identity study runs them: groups of up to 8 pairs
# at one pose bin (1 degree, 1 mm: finer than the simulator's grid, whose theta steps
# are 3 degrees and y, z steps 3.33 mm at `large`, 1.43 mm at `xlarge`; so on the
# simulator a group holds different tools), a quarter of the pairs in ordinary random
# batches so that pose is still learnt. Tool-blind: cttp_jax/data/samplers.py.
POSE_GROUPED_SAMPLER = dict(SAMPLER_DEFAULTS, name="pose_grouped", group_size=8, mix=0.25)
# The authors' batching: six loaders (finger x a third of the grasps) run in turn.
AUTHORS_SAMPLER = dict(SAMPLER_DEFAULTS, name="authors")


def parse_run_arg(arg: str | None, batch_size: int, **extra) -> ml_collections.ConfigDict:
  """The arguments every training config takes, over that config's batch size,
  plus the config's own (`extra`: name=default)."""
  return loader.parse_arg(arg, batch_size=batch_size, seed=42, num_examples=0, **extra)


def base_config() -> ml_collections.ConfigDict:
  """The paper's settings; each config file changes what its scale needs. (One field
  per line, with why: long because it is the one list of every setting.)"""
  c = ml_collections.ConfigDict()
  c.seed = 42

  c.data = ml_collections.ConfigDict()
  c.data.dir = ""  # Set with --data-dir (a built TFDS dataset directory).
  c.data.train_split = "train"
  c.data.image_size = 224
  c.data.augment = False  # The authors used no random augmentation.
  c.data.cache = True  # Preprocess once and keep the split in memory.
  # How the cache holds images: float32, or float16/bfloat16 to halve its memory
  # (pipeline.CACHE_DTYPES); the Bubble's repeated channels are held once anyway.
  c.data.cache_dtype = "float32"
  c.data.num_threads = 2
  c.data.prefetch = 4
  # Which pairs share a batch (cttp_jax/data/samplers.py): "random" (a global shuffle),
  # "pose_grouped" (groups of pairs at one pose bin: conditional negatives), "one_finger"
  # (batches of one finger) or "authors" (the authors' six loaders run in turn).
  c.data.sampler = ml_collections.ConfigDict(dict(SAMPLER_DEFAULTS))
  # A random shift (share of the side), rotation (degrees) and scale (share) drawn
  # separately per sensor (preprocess.IndependentViewAugment); all 0: none, the authors'.
  c.data.view_augment = ml_collections.ConfigDict(dict(VIEW_AUGMENT_DEFAULTS))

  c.model = ml_collections.ConfigDict()
  c.model.encoder = ml_collections.ConfigDict({"name": "resnet50", "width": 64})
  c.model.sensors = sensors_lib.TOUCH2TOUCH
  c.model.share_encoder = True  # One ResNet for both sensors, as the authors.
  c.model.bn_mode = "per_sensor"  # Encoder called once per sensor batch.
  # Running BatchNorm statistics per sensor, so evaluation normalises each
  # sensor as training did; "shared" mixes them (a torch encoder called twice).
  c.model.bn_running = "per_sensor"
  c.model.head_hidden_dim = 2048
  c.model.head_out_dim = 64
  c.model.learnable_temperature = False
  c.model.init_rng_impl = "rbg"  # Threefry init compiles very slowly on CPU.

  c.loss = ml_collections.ConfigDict()
  c.loss.name = "nt_xent"  # SimCLR NT-Xent (the authors' code); "clip_infonce"; "sigmoid".
  c.loss.temperature = 0.5
  # Negatives per anchor, drawn at random each step from the batch (0: all of them).
  c.loss.num_negatives = 0
  # Negatives from the anchor's own block of this many consecutive pairs only (0: the
  # whole batch; losses.py): a batch made of smaller batches, each contrasted alone.
  c.loss.negative_block = 0
  # The sensor pairs aligned: '' every pair of config.model.sensors, or 'a-b,c-d'
  # (losses.pair_mask; e.g. 'bubble-digit,gelslim-digit', the DIGIT as a bridge).
  c.loss.pairs = ""
  c.loss.init_bias = -10.0  # The sigmoid loss's learnt logit bias starts here (SigLIP's).
  # NT-Xent against shortcut features (losses.multi_sensor_nt_xent; these values: off):
  # hard-negative reweighting beta and debiasing tau_plus (Robinson et al. 2021), and
  # implicit feature modification epsilon, weighted alpha (Robinson et al. 2021).
  c.loss.hard_negative_beta = 0.0
  c.loss.debias_tau_plus = 0.0
  c.loss.ifm_epsilon = 0.0
  c.loss.ifm_alpha = 1.0
  # Pose-kernel negatives (losses.POSE_KERNEL_DEFAULTS): theta and y, z bandwidths
  # (0: off) and the weight every negative keeps.
  c.loss.pose_kernel_deg = 0.0
  c.loss.pose_kernel_mm = 0.0
  c.loss.pose_kernel_mix = 0.25

  c.optim = ml_collections.ConfigDict()
  c.optim.learning_rate = 3e-4
  c.optim.weight_decay = 0.0  # The authors list it but do not apply it.
  c.optim.schedule = "constant"  # Or "cosine" (with warmup).
  c.optim.warmup_steps = 0

  c.train = ml_collections.ConfigDict()
  c.train.global_batch_size = 128
  # Training length: set exactly one of these. A batch-size sweep holds the
  # number of examples seen constant.
  c.train.num_epochs = 100
  c.train.num_examples = 0
  c.train.log_every_steps = 50
  c.train.checkpoint_every_steps = 500
  c.train.keep_checkpoints = 2
  # GradCache (cttp_jax/training/gradcache.py): run the encoder this many pairs at a time,
  # BatchNorm per chunk, with the full batch's loss and exact gradient (0: off).
  c.train.chunk_size = 0
  # How the chunks run (gradcache.resolve_loop): 'scan' holds one chunk's
  # activations at a time; 'unroll' is faster on XLA CPU but saves no memory;
  # 'auto' unrolls on the CPU and scans elsewhere.
  c.train.chunk_loop = "auto"

  c.eval_batch_size = 128  # Rows per embedding call when evaluating.
  c.evals = evals_config()
  # Evaluators of c.evals run during training at every log step, on the first
  # max_examples rows of each split they read (learning curves); none by default.
  # They read validation data only (split_map: unseen grasps from unseen_grasps_val,
  # unseen tools from the two halves of unseen_tools_val's grasps), so a preset
  # chosen from the curves never looked at a test split.
  c.train_evals = ml_collections.ConfigDict({
      "names": (), "max_examples": 256,
      "split_map": {"unseen_grasps_test": "unseen_grasps_val",
                    "unseen_tools_val": "unseen_tools_val:a",
                    "unseen_tools_test": "unseen_tools_val:b"}})
  return c


# The encoder's settings: models/resnet.py's ResNet fields and its `name` (tests/cttp_jax/cli/test_train.py
# keeps them equal). Its dtype is config.model.dtype's.
ENCODER_FIELDS = ("name", "stage_sizes", "block", "width", "norm", "groups", "variant",
                  "small_input_stem", "zero_init_residual", "bn_momentum", "norm_epsilon",
                  "materialize_conv_inputs", "conv_weight_grad")
# Fields the code reads where a config has them (with their defaults there) and
# base_config() does not set.
OPTIONAL_FIELDS = {"model.dtype": "float32", "loss.sensors": (), "optim.b2": 0.999,
                   "optim.decay_kernels_only": False, "train_evals.num_points": 0}


def known_fields() -> dict:
  """Every field a CTTP config may have, as a nested dict (cttp-train checks config files
  against it, loader.check_known_fields): base_config()'s, the encoder's, the
  sensor_pairs evaluator's and OPTIONAL_FIELDS."""
  known = base_config().to_dict()
  known["model"]["encoder"] = dict.fromkeys(ENCODER_FIELDS)
  known["evals"]["sensor_pairs"] = sensor_pairs_config()
  known["train_evals"]["split_map"] = loader.OPEN  # Any split can be mapped.
  for key, value in OPTIONAL_FIELDS.items():
    section, field = key.split(".")
    known[section][field] = value
  return known


def train_on_examples(c: ml_collections.ConfigDict, num_examples: int) -> ml_collections.ConfigDict:
  """Sets the run's length to `num_examples` pairs (none when 0); returns `c`.

  Logs and checkpoints then keep a similar wall-clock rhythm whatever the
  batch size: about 20 logs (at most every 50 steps) and 4 checkpoints.
  """
  if not num_examples:
    return c
  from cttp_jax.training import config_checks  # pylint: disable=g-import-not-at-top
  c.train.num_epochs = 0
  c.train.num_examples = num_examples
  steps = config_checks.total_steps(c)
  c.train.log_every_steps = max(1, min(50, steps // 20))
  c.train.checkpoint_every_steps = max(10, steps // 4)
  return c


def add_sensor_pairs_eval(c: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
  """Adds the sensor_pairs evaluator (every ordered pair of the run's sensors) with
  the settings of `c`'s own linear probe, pose head and alignment; returns `c`."""
  probe, pose, align = c.evals.linear_probe, c.evals.pose, c.evals.alignment
  with c.unlocked():
    c.evals.sensor_pairs = sensor_pairs_config(
        probe_learning_rate=probe.learning_rate, probe_epochs=probe.epochs,
        pose_epochs=pose.epochs, gallery_size=align.gallery_size, k=align.k,
        feature=probe.feature, seed=probe.seed)
  return c


def three_sensors(c: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
  """`c` on the simulated three-sensor datasets (synthetic_touch *3 configs): every
  pair of the Soft Bubble, the GelSlim and the DIGIT aligned, evaluated per pair."""
  c.model.sensors = sensors_lib.SIMULATED
  return add_sensor_pairs_eval(c)


def evals_config(*, probe_learning_rate: float = 3e-4, probe_epochs: int = 20, pose_epochs: int = 50, gallery_size: int = 128,
                 tsne_max_points: int = 1000, paper_batch_size: int = 256,
                 paper_train_rows: int = 5000) -> ml_collections.ConfigDict:
  """config.evals: evaluator name -> its settings (cttp_jax/evaluation/evaluators/).

  The authors' probe settings (docs/paper_settings.md §2) and our documented
  choices where they state none (pose head, metrics). Every evaluator reads
  the backbone feature h, as the authors probe, and seed 0.
  """
  shared = {"feature": "h", "seed": 0}
  probe = {"learning_rate": probe_learning_rate, "epochs": probe_epochs, "batch_size": 256}
  pose = {"learning_rate": 1e-3, "epochs": pose_epochs, "batch_size": 256}
  c = ml_collections.ConfigDict()
  # The quick end-of-training check of cttp-train; a fixed gallery compares across runs.
  c.retrieval = {"split": "unseen_grasps_test", "gallery_size": gallery_size, "seed": 0}
  c.knn = {"feature": "h", "k": 10}
  c.linear_probe = dict(shared, **probe)
  # The authors' probe protocol exactly (evaluators/paper_probe.py: their row order, 5,000
  # train rows, unseen tools cut 80/10/10 in order), for figures beside the paper's chart.
  c.paper_probe = dict(shared, learning_rate=3e-4, epochs=20, batch_size=paper_batch_size,
                       train_rows=paper_train_rows)
  c.pose = dict(shared, **pose)
  c.alignment = {"gallery_size": gallery_size, "k": 10, "seed": 0}
  # What each frame's nearest other-sensor frame shares with it: grasp, tool or pose.
  # Near pose: within 3.5 mm in y and z and 3 degrees in theta (about one step of the
  # simulated grasp grid, docs/reports/scaling/report.md).
  c.partners = {"split": "unseen_grasps_test", "key": "z", "pose_tolerance_mm": 3.5,
                "pose_tolerance_deg": 3.0}
  c.insertion = dict(shared, num_trials=30, theta_tol_deg=5.0, yz_tol_mm=2.0, probe=probe,
                     pose=pose)
  c.tsne = dict(shared, max_points=tsne_max_points)
  return c


def sensor_pairs_config(*, probe_learning_rate: float = 3e-4, probe_epochs: int = 20,
                        pose_epochs: int = 50, gallery_size: int = 128, k: int = 10,
                        feature: str = "h", seed: int = 0) -> dict:
  """Settings of the sensor_pairs evaluator (every ordered pair of K sensors), the
  linear_probe's, pose's and alignment's defaults of evals_config. Not in
  evals_config: enable it with `c.evals.sensor_pairs = common.sensor_pairs_config()`.
  """
  return {"feature": feature, "seed": seed,
          "probe": {"learning_rate": probe_learning_rate, "epochs": probe_epochs,
                    "batch_size": 256},
          "pose": {"learning_rate": 1e-3, "epochs": pose_epochs, "batch_size": 256},
          "gallery_size": gallery_size, "k": k}
