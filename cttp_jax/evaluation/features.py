"""Embedding dataset splits with any encoder, cached on disk with their labels.

An encoder is anything with
  * `embed(images, sensor, batch_size) -> (h, z)` on preprocessed images,
  * `image_size` (the input size it was trained at),
  * `identity()`, a JSON-able dict naming it exactly (for a CTTP run: its
    config and checkpoint step).
A cache file is keyed by a hash of the encoder's identity, the dataset's
fingerprint and the split. A cache made by another encoder (or for another
dataset) is never reused: loading it is an error unless `refresh` asks for
recomputation.
"""

from __future__ import annotations

import hashlib
import json
import os
from typing import Any, Mapping, Protocol, Sequence

import numpy as np

from cttp_jax import timing
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import pipeline
from cttp_jax.rundir import io_util

LABELS = ("tool", "finger", "pose", "grasp_id")


class Encoder(Protocol):
  image_size: int
  # Optional `sensors`: the only sensors it embeds (a CTTP run's); absent or None: any.

  def identity(self) -> dict[str, Any]:
    ...

  def embed(self, images: np.ndarray, sensor: str, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
    ...


class FeatureCacheMismatch(ValueError):
  """A feature cache on disk was made by another encoder or for another dataset."""


def encoder_sensors(encoder: Encoder, ds: dataset_lib.PairedDataset) -> tuple[str, ...]:
  """The dataset's sensors that `encoder` embeds, in the dataset's order."""
  own = getattr(encoder, "sensors", None)
  found = tuple(s for s in ds.sensor_names if own is None or s in own)
  if len(found) < 1 or (own is not None and len(found) < len(own)):
    raise dataset_lib.DatasetError(
        f"{ds.directory}: the encoder embeds sensors {tuple(own or ())}, the dataset has "
        f"{ds.sensor_names}")
  return found


def cache_key(encoder: Encoder, ds: dataset_lib.PairedDataset, split: str) -> str:
  payload = json.dumps({"encoder": encoder.identity(), "dataset": ds.fingerprint(),
                        "split": split, "image_size": encoder.image_size}, sort_keys=True)
  return hashlib.sha256(payload.encode()).hexdigest()[:16]


@timing.timed("features")
def compute_features(encoder: Encoder, ds: dataset_lib.PairedDataset, split: str,
                     batch_size: int = 128, max_examples: int | None = None
                     ) -> dict[str, dict[str, np.ndarray]]:
  """{sensor: {'h', 'z', 'tool', 'finger', 'pose', 'grasp_id'}}, rows paired, for
  each sensor of the dataset that the encoder embeds (encoder_sensors).

  With `max_examples`, only the split's first rows (a fixed subset, e.g. for
  evaluating during training).
  """
  if max_examples is not None and max_examples <= 0:
    raise ValueError(f"max_examples must be positive, got {max_examples}")
  sensors = encoder_sensors(encoder, ds)
  columns = {k: [] for k in sensors + LABELS}
  seen = 0
  for batch, valid in pipeline.eval_batches(ds, split, encoder.image_size, batch_size):
    for k in columns:
      columns[k].append(batch[k][:valid])
    seen += valid
    if max_examples is not None and seen >= max_examples:
      break
  arrays = {k: np.concatenate(v)[:max_examples] for k, v in columns.items()}
  labels = {k: arrays[k] for k in LABELS}
  out = {}
  for sensor in sensors:
    h, z = encoder.embed(arrays[sensor], sensor, batch_size)
    out[sensor] = {"h": h, "z": z, **labels}
  return out


def _paths(cache_dir: str, split: str) -> tuple[str, str]:
  return os.path.join(cache_dir, f"{split}.npz"), os.path.join(cache_dir, f"{split}.json")


def _save(cache_dir: str, split: str, feats, meta) -> None:
  os.makedirs(cache_dir, exist_ok=True)
  npz, side = _paths(cache_dir, split)
  flat = {f"{s}/{k}": v for s, d in feats.items() for k, v in d.items()}
  io_util.write_atomic(npz, lambda tmp: np.savez(tmp, **flat))
  io_util.write_json_atomic(side, meta)  # Written last: it marks the cache complete.


def load_cached(cache_dir: str, split: str) -> tuple[dict, dict]:
  """(features, metadata) of a cache written by `split_features`."""
  npz, side = _paths(cache_dir, split)
  if not (os.path.exists(npz) and os.path.exists(side)):
    raise FileNotFoundError(f"No cached features for split {split!r} in {cache_dir}")
  with open(side) as f:
    meta = json.load(f)
  with np.load(npz) as data:
    feats = {}
    for name in data.files:
      sensor, key = name.split("/", 1)
      feats.setdefault(sensor, {})[key] = data[name]
  return feats, meta


def split_features(encoder: Encoder, ds: dataset_lib.PairedDataset, split: str, cache_dir: str,
                   *, refresh: bool = False, batch_size: int = 128) -> dict:
  """Features of `split`, from the cache when it was made by this very encoder."""
  key = cache_key(encoder, ds, split)
  npz, side = _paths(cache_dir, split)
  if os.path.exists(side) and not refresh:
    feats, meta = load_cached(cache_dir, split)
    if meta.get("key") != key:
      raise FeatureCacheMismatch(
          f"{side}: features cached by another encoder or dataset (key {meta.get('key')}, "
          f"this one {key}: encoder {meta.get('encoder_name')!r} at step {meta.get('step')}). "
          "Refusing to reuse them; rerun with --refresh-features to recompute.")
    return feats
  feats = compute_features(encoder, ds, split, batch_size)
  identity = encoder.identity()
  _save(cache_dir, split, feats, {"key": key, "split": split, "encoder_name": identity.get("name"),
                                  "step": identity.get("step"), "dataset": ds.fingerprint(),
                                  "num_examples": int(len(next(iter(feats.values()))["tool"]))})
  return feats


def all_features(encoder: Encoder, ds: dataset_lib.PairedDataset, splits: Sequence[str],
                 cache_dir: str, *, refresh: bool = False, batch_size: int = 128
                 ) -> dict[str, dict]:
  for split in splits:  # Fail on a missing split before any embedding work.
    ds.num_examples(split)
  return {split: split_features(encoder, ds, split, cache_dir, refresh=refresh,
                                batch_size=batch_size) for split in splits}


# A split name with a half, "unseen_tools_val:a": the rows of one half of its grasps
# (grasp_half), so heads can be trained on one half and tested on the other.
HALVES = ("a", "b")


def parse_source(name: str) -> tuple[str, str | None]:
  """"split" -> (split, None); "split:a" / "split:b" -> (split, half)."""
  split, sep, half = name.partition(":")
  if sep and half not in HALVES:
    raise ValueError(f"split {name!r}: a half is one of {', '.join(HALVES)} (e.g. "
                     f"{split}:a), got {half!r}")
  return split, (half if sep else None)


def grasp_half(feats: Mapping[str, Mapping[str, np.ndarray]], half: str) -> dict:
  """The rows of {sensor: feats} whose grasp falls in `half` of the grasps: the grasps
  (tool, grasp_id) in sorted order, permuted with seed 0, the first ceil(n / 2) in 'a'.
  Both fingers of a grasp, and every sensor's row of it, land in the same half."""
  first = next(iter(feats.values()))
  keys = np.stack([np.asarray(first["tool"], np.int64), np.asarray(first["grasp_id"], np.int64)], 1)
  grasps, row_grasp = np.unique(keys, axis=0, return_inverse=True)
  order = np.random.default_rng(0).permutation(len(grasps))
  in_a = np.zeros(len(grasps), bool)
  in_a[order[:(len(grasps) + 1) // 2]] = True
  rows = in_a[row_grasp.reshape(-1)] == (half == HALVES[0])
  return {s: {k: np.asarray(v)[rows] for k, v in d.items()} for s, d in feats.items()}


def view(found: Mapping[str, Mapping], source: str) -> dict:
  """The features a split name of `split_map` reads: a computed split, or a half of one."""
  split, half = parse_source(source)
  return dict(found[split]) if half is None else grasp_half(found[split], half)


def concat_features(parts: Sequence[Mapping[str, Mapping[str, np.ndarray]]]) -> dict:
  """Row-wise concatenation of several splits' {sensor: {key: array}} (the first's sensors)."""
  return {s: {k: np.concatenate([p[s][k] for p in parts]) for k in parts[0][s]} for s in parts[0]}
