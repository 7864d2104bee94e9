"""What a training config means, checked once before any data is read or file written.

`check_config` validates a CTTP config whole (each error names its key);
`total_steps` is the one place the project derives a run's step count;
`input_config`, `step_options` and `supervised_sensors` turn the config into
what the input pipeline and the step take.
"""

from __future__ import annotations

from typing import Any, Sequence

import ml_collections

from cttp_jax import losses
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import pipeline
from cttp_jax.data import preprocess as preprocess_lib
from cttp_jax.data import samplers
from cttp_jax.models import cttp as cttp_lib
from cttp_jax.models import resnet as resnet_lib
from cttp_jax.training import gradcache
from cttp_jax.training import state as state_lib


def total_steps(config: ml_collections.ConfigDict, num_train_examples: int | None = None) -> int:
  """Optimiser steps of a run: the one place the project derives them.

  `num_train_examples` (the train split's size) is needed only when the length
  is in epochs; a length in examples (`train.num_examples`) fixes the steps alone.
  """
  t = config.train
  bs = t.global_batch_size
  if bs <= 0:
    raise ValueError(f"config.train.global_batch_size must be positive, got {bs}")
  if bool(t.num_epochs) == bool(t.num_examples):
    raise ValueError("Set exactly one of config.train.num_epochs and config.train.num_examples "
                     f"(got num_epochs={t.num_epochs}, num_examples={t.num_examples}); on the "
                     "command line --config.train.num_examples=N (or num_epochs=N) alone does "
                     "it: it sets the other to 0")
  if t.num_epochs:
    if t.num_epochs < 0:
      raise ValueError(f"config.train.num_epochs must be positive, got {t.num_epochs}")
    if num_train_examples is None:
      raise ValueError("config.train.num_epochs is set: the number of steps needs the train "
                       "split's size (num_train_examples)")
    steps = t.num_epochs * pipeline.steps_per_epoch(num_train_examples, bs)
  else:
    if t.num_examples < 0:
      raise ValueError(f"config.train.num_examples must be positive, got {t.num_examples}")
    steps = t.num_examples // bs
  if steps <= 0:
    length = (f"{t.num_examples} examples" if t.num_examples else
              f"{t.num_epochs} epochs of {num_train_examples} train examples")
    raise ValueError(f"Training would run 0 steps ({length}, batch {bs}); lengthen it or "
                     "lower the batch size")
  return steps


def check_batch_fits(config: ml_collections.ConfigDict, ds: dataset_lib.PairedDataset) -> None:
  """Raises ValueError, with the largest batch that fits, when one global batch is more
  than the train split holds (checked before the split is read)."""
  split, batch = config.data.train_split, config.train.global_batch_size
  size = ds.num_examples(split)
  if batch > size:
    raise ValueError(f"config.train.global_batch_size is {batch}, more than the {size} pairs "
                     f"of split {split!r} of {ds.directory}: lower it to {size} or less "
                     f"(e.g. --config.train.global_batch_size={_fitting_batch(size)}) or train "
                     "on a larger dataset")


def _fitting_batch(size: int) -> int:
  """The largest power of two up to `size` (a batch that fits the split)."""
  return 1 << (size.bit_length() - 1) if size > 0 else 1


def supervised_sensors(config: ml_collections.ConfigDict, ds: dataset_lib.PairedDataset
                       ) -> tuple[str, ...]:
  """The sensors whose tool labels train a supervised run (config.loss.sensors,
  default all); () for a contrastive run. Checks the head can hold every tool."""
  if config.loss.name != losses.SUPERVISED:
    return ()
  sensors = tuple(config.loss.get("sensors", None) or config.model.sensors)
  unknown = [s for s in sensors if s not in config.model.sensors]
  if unknown:
    raise ValueError(f"config.loss.sensors has {unknown}, not among config.model.sensors "
                     f"{tuple(config.model.sensors)}")
  if config.model.head_out_dim < len(ds.tool_names):
    raise ValueError(f"config.model.head_out_dim is {config.model.head_out_dim}: a supervised "
                     f"run needs one logit per tool ({len(ds.tool_names)} in {ds.directory})")
  return sensors


def input_config(config: ml_collections.ConfigDict, fields: Sequence[str] = ()
                 ) -> pipeline.InputConfig:
  """The input pipeline's settings; `fields`: the example fields the batches keep
  (the step's batch_keys; empty: all)."""
  d = config.data
  return pipeline.InputConfig(image_size=d.image_size, fields=tuple(fields),
                              global_batch_size=config.train.global_batch_size,
                              seed=config.seed, augment=d.augment, cache=d.cache,
                              cache_dtype=d.get("cache_dtype", "float32"),
                              num_threads=d.num_threads, prefetch=d.prefetch,
                              sampler=samplers.SamplerConfig.from_config(d.get("sampler")),
                              view_augment=tuple(sorted(preprocess_lib.check_view_augment(
                                  d.get("view_augment")).items())))


def check_positive(config: ml_collections.ConfigDict, keys) -> None:
  """Raises ValueError naming the first of `keys` (dotted) that is not a positive integer."""
  for key in keys:
    value = config
    for part in key.split("."):
      value = value[part]
    if isinstance(value, bool) or not isinstance(value, int):
      raise ValueError(f"config.{key} must be an integer, got {value!r}")
    if value <= 0:
      raise ValueError(f"config.{key} must be positive, got {value}")


def check_training_config(config: ml_collections.ConfigDict) -> None:
  """What every trainer's config needs, checked before any data is read or file written."""
  if not config.data.dir:
    raise ValueError("config.data.dir is empty: pass --data-dir (a built dataset directory)")
  check_positive(config, ("data.image_size", "data.num_threads", "data.prefetch",
                          "train.global_batch_size", "train.log_every_steps",
                          "train.checkpoint_every_steps", "train.keep_checkpoints"))
  if config.optim.warmup_steps < 0:
    raise ValueError(f"config.optim.warmup_steps must be >= 0, got {config.optim.warmup_steps}")
  state_lib.make_optimizer(config, total_steps=1)  # Its own checks name the optim.* keys.
  if config.get("train_evals") and config.train_evals.names:
    from cttp_jax.evaluation import registry  # pylint: disable=g-import-not-at-top
    registry.check(registry.select(config.evals, config.train_evals.names))


def check_config(config: ml_collections.ConfigDict) -> None:
  """Validates a CTTP config whole; each error names its key (config.loss.temperature ...)."""
  check_training_config(config)
  loss, model = config.loss, config.model
  if loss.name not in losses.LOSSES + (losses.SUPERVISED,):
    raise ValueError(f"config.loss.name must be one of "
                     f"{', '.join(losses.LOSSES + (losses.SUPERVISED,))}, got {loss.name!r}")
  low, high = cttp_lib.CTTPModel.min_temperature, cttp_lib.CTTPModel.max_temperature
  if not isinstance(loss.temperature, (int, float)) or loss.temperature <= 0:
    raise ValueError(f"config.loss.temperature must be > 0, got {loss.temperature!r}")
  if not low <= loss.temperature <= high:
    raise ValueError(f"config.loss.temperature must be in [{low}, {high}] (the model's "
                     f"temperature bounds), got {loss.temperature}")
  if model.encoder.get("name") not in resnet_lib.ARCHITECTURES:
    raise ValueError(f"config.model.encoder.name must be one of "
                     f"{', '.join(resnet_lib.ARCHITECTURES)}, got {model.encoder.get('name')!r}")
  state_lib.compute_dtype(model.get("dtype", "float32"))
  sampler = samplers.SamplerConfig.from_config(config.data.get("sampler"))  # Errors name the key.
  sampler.block_size(config.train.global_batch_size)
  preprocess_lib.check_view_augment(config.data.get("view_augment"))
  losses.check_hard_negatives(loss.name, **hard_negative_options(config))
  options = step_options(config)
  if loss.name != losses.SUPERVISED:
    batch = config.train.global_batch_size
    if not losses.available_negatives(loss.name, batch, len(model.sensors)):
      raise ValueError(f"config.train.global_batch_size is {batch}, but {loss.name} contrasts "
                       "each pair with the other pairs of its batch: it needs at least 2 (with "
                       "none, its loss is 0 whatever the encoder)")
    losses.check_num_negatives(loss.name, options["num_negatives"],
                               config.train.global_batch_size, len(model.sensors))
    losses.check_negative_block(options["negative_block"], config.train.global_batch_size,
                                options["num_negatives"])
    if losses.pair_mask(tuple(model.sensors), options["pairs"]) is not None and \
        options["num_negatives"]:
      raise ValueError("config.loss.num_negatives and config.loss.pairs cannot be combined: "
                       "subsampled negatives are drawn over all sensors")
  elif options["pairs"]:
    raise ValueError(f"config.loss.pairs is {options['pairs']!r}, but the supervised loss "
                     "has no sensor pairs; leave it ''")
  gradcache.check_chunk_size(options["chunk_size"], config.train.global_batch_size)
  gradcache.resolve_loop(options["chunk_loop"])
  for key, allowed in (("bn_mode", cttp_lib.BN_MODES), ("bn_running", cttp_lib.BN_RUNNING)):
    if model.get(key, allowed[0]) not in allowed:
      raise ValueError(f"config.model.{key} must be one of {', '.join(allowed)}, "
                       f"got {model[key]!r}")
  if config.train.num_examples:
    total_steps(config)
  else:  # Its length needs the split's size; check it as if the split were one batch.
    total_steps(config, config.train.global_batch_size)


def hard_negative_options(config: ml_collections.ConfigDict) -> dict[str, float]:
  """The NT-Xent variants' settings (losses.multi_sensor_nt_xent); absent: the plain loss."""
  return {k: float(config.loss.get(k, default)) for k, default in losses.HARD_NEGATIVE_DEFAULTS.items()}


def batch_keys(config: ml_collections.ConfigDict, sensors: Sequence[str], supervised: Sequence[str]
               ) -> tuple[str, ...]:
  """The batch fields the step reads: each sensor's input, the tool labels for the
  supervised loss, and pose and finger for pose-kernel negatives."""
  kernel = hard_negative_options(config)["pose_kernel_deg"]
  return (tuple(sensors) + (("tool",) if supervised else ())
          + (("pose", "finger") if kernel else ()))


def step_options(config: ml_collections.ConfigDict) -> dict[str, Any]:
  """train_step's optional behaviours; fields absent from a config (all runs made
  before them) keep the plain step, so those runs still resume."""
  return {"num_negatives": config.loss.get("num_negatives", 0),
          "chunk_size": config.train.get("chunk_size", 0),
          "chunk_loop": config.train.get("chunk_loop", "auto"),
          "pairs": config.loss.get("pairs", ""),
          "negative_block": config.loss.get("negative_block", 0),
          "hard_negatives": tuple(sorted(hard_negative_options(config).items()))}
