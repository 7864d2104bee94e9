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

  c.eval = ml_collections.ConfigDict()
  c.eval.retrieval_split = "unseen_grasps_test"
  c.eval.gallery_size = 128
  c.eval.batch_size = 128
  return c
