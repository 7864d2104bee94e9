"""grain input pipelines over a built dataset.

Training: source -> preprocess -> seeded shuffle (reshuffled every epoch) ->
repeat -> optional paired augmentation -> shard by JAX process -> batch
(drop_remainder) -> threaded prefetch. The returned grain iterator's state is
checkpointable, so a resumed run sees exactly the batches it would have seen.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Iterator, Sequence

import grain
import jax
import numpy as np
from tqdm import tqdm

from cttp_jax import timing
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import preprocess as preprocess_lib
from cttp_jax.data import samplers
from cttp_jax.data import stats as stats_lib


@dataclasses.dataclass(frozen=True)
class InputConfig:
  image_size: int
  global_batch_size: int
  seed: int = 42
  augment: bool = False
  # Which pairs share a batch (samplers.SamplerConfig; default: grain's seeded shuffle).
  sampler: samplers.SamplerConfig = samplers.SamplerConfig()
  # Independent random shift / rotation / scale per sensor (preprocess.IndependentViewAugment).
  view_augment: tuple[tuple[str, float], ...] = ()
  cache: bool = True  # Preprocess each example once and keep it in memory.
  cache_dtype: str = "float32"  # How the cache holds images (CACHE_DTYPES).
  # The example fields the batches keep (empty: all); a contrastive run keeps its
  # sensors' images (and pose and finger for pose-kernel negatives), never the tool.
  fields: tuple[str, ...] = ()
  num_threads: int = 2
  prefetch: int = 4

  def __post_init__(self):
    for name in ("image_size", "global_batch_size", "num_threads", "prefetch"):
      value = getattr(self, name)
      if not isinstance(value, (int, np.integer)) or value <= 0:
        raise ValueError(f"InputConfig.{name} must be a positive integer, got {value!r}")
    _storage_dtype(self.cache_dtype)


# How the cache may hold preprocessed images (config.data.cache_dtype).
CACHE_DTYPES = ("float32", "float16", "bfloat16")


def _storage_dtype(name: str) -> np.dtype:
  if name not in CACHE_DTYPES:
    raise ValueError(f"config.data.cache_dtype must be one of {CACHE_DTYPES}, got {name!r}")
  if name == "bfloat16":
    import ml_dtypes  # pylint: disable=g-import-not-at-top  # Ships with jax.
    return np.dtype(ml_dtypes.bfloat16)
  return np.dtype(name)


def _is_image(value) -> bool:
  return isinstance(value, np.ndarray) and value.ndim == 3 and value.dtype == np.float32


def _same_channels(image: np.ndarray) -> bool:
  return image.shape[-1] > 1 and bool(np.all(image == image[..., :1]))


class _StackedExamples(Sequence):
  """Preprocessed examples held as stacked arrays; indexable like a source.

  Images can be held compactly, and are given back as float32 with all their
  channels: in a 16-bit float type (`dtype`), and as one channel where every
  example's channels are equal (the Bubble's depth, repeated to 3 channels),
  which is exact. Filled one example at a time, so building the cache never
  holds more than the cache and one example.
  """

  def __init__(self, first: dict[str, np.ndarray], size: int, dtype: str = "float32"):
    storage = _storage_dtype(dtype)
    self._len = size
    self._channels = {k: v.shape[-1] for k, v in first.items() if _is_image(v)}
    self._single = {k for k in self._channels if _same_channels(first[k])}
    self._arrays = {}
    for k, v in first.items():
      v = np.asarray(v)
      shape = v.shape[:-1] + (1,) if k in self._single else v.shape
      self._arrays[k] = np.empty((size,) + shape, storage if k in self._channels else v.dtype)
    self[0] = first

  def __setitem__(self, index: int, example: dict[str, np.ndarray]):
    for k, v in example.items():
      if k in self._single and not _same_channels(v):  # Not repeated after all: widen.
        self._arrays[k] = np.repeat(self._arrays[k], self._channels[k], axis=-1)
        self._single.discard(k)
      self._arrays[k][index] = v[..., :1] if k in self._single else v

  def __len__(self):
    return self._len

  def __getitem__(self, index):
    out = {}
    for k, v in self._arrays.items():
      x = v[index]
      if k in self._channels:
        x = x.astype(np.float32, copy=False)
        if k in self._single:
          x = np.repeat(x, self._channels[k], axis=-1)
      out[k] = x
    return out

  @property
  def nbytes(self) -> int:
    return sum(v.nbytes for v in self._arrays.values())


def preprocessor(ds: dataset_lib.PairedDataset, image_size: int) -> preprocess_lib.Preprocess:
  """Preprocessing of every sensor the dataset lists (its metadata)."""
  norm = preprocess_lib.Normalisation.from_stats(stats_lib.load_or_compute_stats(ds),
                                                 ds.sensor_names)
  return preprocess_lib.Preprocess(image_size=image_size, norm=norm, sensors=ds.sensor_names)


def describe_preprocessing(ds: dataset_lib.PairedDataset, image_size: int) -> dict:
  """preprocess.describe() of this dataset's statistics and sensors."""
  return preprocess_lib.describe(preprocessor(ds, image_size).norm, image_size, ds.sensors)


# Every split of two datasets at two sizes (a study's variants), so a process that
# trains and evaluates several runs preprocesses each split once.
@functools.lru_cache(maxsize=20)
@timing.timed("preprocess")
def _cached_split(ds: dataset_lib.PairedDataset, split: str, image_size: int,
                  dtype: str = "float32") -> _StackedExamples:
  source = ds.source(split)
  if not len(source):
    raise dataset_lib.DatasetError(f"{ds.directory}: split {split!r} is empty")
  fn = preprocessor(ds, image_size)
  try:
    cache = _StackedExamples(fn.map(source[0]), len(source), dtype)
    for i in tqdm(range(1, len(source)), desc=f"preprocess {split}", leave=False):
      cache[i] = fn.map(source[i])
  except RuntimeError as e:  # Riegeli reports a damaged chunk as RuntimeError.
    raise dataset_lib.damaged_read(ds, e) from None
  return cache


def preprocessed_split(ds: dataset_lib.PairedDataset, split: str, image_size: int,
                       cache: bool = True, cache_dtype: str = "float32") -> grain.MapDataset:
  """A MapDataset of preprocessed examples of `split`, in dataset order; with the
  cache, images are held as `cache_dtype` (CACHE_DTYPES) and given back as float32."""
  if cache:
    return grain.MapDataset.source(_cached_split(ds, split, image_size, cache_dtype))
  return grain.MapDataset.source(ds.source(split)).map(preprocessor(ds, image_size))


LABEL_KEYS = ("tool", "finger", "grasp_id", "pose")


def split_labels(ds: dataset_lib.PairedDataset, split: str, image_size: int, cache: bool = True,
                 cache_dtype: str = "float32", keys: Sequence[str] = LABEL_KEYS
                 ) -> dict[str, np.ndarray]:
  """{label: [N] or [N, 3] array} of `keys` of a split in dataset order (the samplers
  ask for samplers.LABELS only): from the preprocessed cache when there is one, else
  from the decoded rows."""
  if cache:
    arrays = _cached_split(ds, split, image_size, cache_dtype)._arrays  # pylint: disable=protected-access
    return {k: np.asarray(arrays[k]) for k in keys}
  source = ds.source(split)
  fn = preprocessor(ds, image_size)
  rows = [fn.map(source[i]) for i in range(len(source))]
  return {k: np.stack([r[k] for r in rows]) for k in keys}


class _KeepFields:
  """An example with only `fields` (what the training step reads)."""

  def __init__(self, fields: Sequence[str]):
    self.fields = tuple(fields)

  def __call__(self, example: dict) -> dict:
    return {k: example[k] for k in self.fields}


def _local_batch_size(global_batch_size: int, process_count: int) -> int:
  if global_batch_size % process_count:
    raise ValueError(f"global batch size {global_batch_size} is not divisible by the "
                     f"number of JAX processes ({process_count})")
  return global_batch_size // process_count


def steps_per_epoch(num_examples: int, global_batch_size: int) -> int:
  return num_examples // global_batch_size


def train_dataset(ds: dataset_lib.PairedDataset, split: str, config: InputConfig,
                  num_epochs: int | None = None, process_index: int | None = None,
                  process_count: int | None = None) -> grain.IterDataset:
  """The training pipeline; iterate it with `iter(...)` and checkpoint the iterator."""
  process_index = jax.process_index() if process_index is None else process_index
  process_count = jax.process_count() if process_count is None else process_count
  local_batch = _local_batch_size(config.global_batch_size, process_count)
  mds = preprocessed_split(ds, split, config.image_size, config.cache, config.cache_dtype)
  if len(mds) < config.global_batch_size:
    raise ValueError(f"split {split!r} has {len(mds)} examples, fewer than one global "
                     f"batch of {config.global_batch_size}")
  if config.sampler.name == "random":
    mds = mds.seed(config.seed).shuffle().repeat(num_epochs)
  else:
    if num_epochs is not None:
      raise ValueError(f"the {config.sampler.name} sampler repeats forever; num_epochs must be None")
    # Tool-blind by construction: the sampler is handed its own labels only.
    labels = split_labels(ds, split, config.image_size, config.cache, config.cache_dtype,
                          samplers.LABELS)
    samplers.check_groupable(labels, config.sampler, config.global_batch_size,
                             f"{ds.directory} split {split!r}")
    mds = samplers.OrderedEpochs(mds.seed(config.seed), labels, config.global_batch_size,
                                 config.sampler, config.seed)
  if config.fields:
    mds = mds.map(_KeepFields(config.fields))
  if config.augment:
    mds = mds.random_map(preprocess_lib.PairedAugment())
  view = dict(config.view_augment)
  if any(view.values()):
    mds = mds.random_map(preprocess_lib.IndependentViewAugment(**view))
  # Process p takes elements p, p + P, ...: the global batch is the same
  # set of examples whatever the number of processes.
  mds = mds[process_index::process_count]
  mds = mds.batch(local_batch, drop_remainder=True)
  return mds.to_iter_dataset(grain.ReadOptions(num_threads=config.num_threads,
                                               prefetch_buffer_size=config.prefetch))


def eval_batches(ds: dataset_lib.PairedDataset, split: str, image_size: int, batch_size: int,
                 cache: bool = True) -> Iterator[tuple[dict[str, np.ndarray], int]]:
  """Yields (batch, num_valid) over a whole split in order; the last batch is
  padded by repeating its final example so every batch has one shape (no
  recompiles)."""
  mds = preprocessed_split(ds, split, image_size, cache)
  n = len(mds)
  for start in range(0, n, batch_size):
    idx = list(range(start, min(start + batch_size, n)))
    num_valid = len(idx)
    idx += [idx[-1]] * (batch_size - num_valid)
    examples = [mds[i] for i in idx]
    yield {k: np.stack([e[k] for e in examples]) for k in examples[0]}, num_valid
