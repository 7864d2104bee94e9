"""Fields shared by every CTTP pretraining config; presets override them."""

import ml_collections


def base_config() -> ml_collections.ConfigDict:
  c = ml_collections.ConfigDict()
  c.seed = 42

  c.data = ml_collections.ConfigDict()
  c.data.dir = ""  # Set with --data-dir (a built TFDS dataset directory).
  c.data.train_split = "train"
  c.data.image_size = 224
  c.data.augment = False  # The authors used no random augmentation.
  c.data.cache = True  # Preprocess once and keep the split in memory.
  c.data.num_threads = 2
  c.data.prefetch = 4

  c.model = ml_collections.ConfigDict()
  c.model.encoder = ml_collections.ConfigDict({"name": "resnet50", "width": 64})
  c.model.sensors = ("bubble", "gelslim")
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
  c.loss.name = "nt_xent"  # SimCLR NT-Xent (the authors' code); or "clip_infonce".
  c.loss.temperature = 0.5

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

  c.eval = eval_config()
  return c


def eval_config() -> ml_collections.ConfigDict:
  """Downstream evaluation: the authors' probe settings (docs/paper_settings.md §2) and our
  documented choices where they state none (pose head, metrics)."""
  c = ml_collections.ConfigDict()
  c.feature = "h"  # The 2048-d backbone feature, as the authors probe.
  c.batch_size = 128
  c.retrieval_split = "unseen_grasps_test"  # For the quick end-of-training check.
  c.probe = ml_collections.ConfigDict({"learning_rate": 3e-4, "epochs": 20, "batch_size": 256})
  c.pose = ml_collections.ConfigDict({"learning_rate": 1e-3, "epochs": 50, "batch_size": 256})
  c.gallery_size = 128  # Fixed, so retrieval compares across runs.
  c.knn_k = 10
  c.tsne_max_points = 1000
  c.insertion = ml_collections.ConfigDict({"num_trials": 30, "theta_tol_deg": 5.0,
                                           "yz_tol_mm": 2.0})
  c.seed = 0
  return c
