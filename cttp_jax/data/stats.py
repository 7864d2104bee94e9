"""Normalisation statistics, computed on the train split and stored beside it.

The authors normalise the Bubble imprint with one mean/std and the GelSlim
difference image per channel; any further sensor is normalised by its kind
(data_prep/sensors.py). We compute the same quantities on whatever
dataset is used (real or simulated) and store them as `cttp_stats.json` in the
dataset's version directory, written atomically. The builders write that file
at build time (data_prep/norm_stats.py, in this format); this module reads it,
and computes it for a dataset built without it.
"""

from __future__ import annotations

import json
import os

import numpy as np

from cttp_jax.data import dataset as dataset_lib
from cttp_jax.rundir import io_util
from data_prep import norm_stats

STATS_FILE = "cttp_stats.json"
STATS_VERSION = 1


def rgb_difference(frame: np.ndarray, reference: np.ndarray) -> np.ndarray:
  """An RGB sensor's signal (the GelSlim's, the DIGIT's): (frame - reference) / 255,
  float32 (H, W, 3)."""
  return (frame.astype(np.float32) - reference.astype(np.float32)) * np.float32(1 / 255)


def compute_stats(ds: dataset_lib.PairedDataset, split: str = "train") -> dict:
  """Mean/std of each sensor's signal (data_prep/norm_stats.py, which the builders
  run at build time): the Bubble imprint, the per-channel RGB differences.

  Uses up to 2,000 evenly spaced examples (deterministic), merged in float64.
  """
  source = ds.source(split)
  if len(source) == 0:
    raise dataset_lib.DatasetError(f"{ds.directory}: split {split!r} is empty")
  return norm_stats.compute_stats(source, split, sensors=ds.sensor_names)


def _validate(stats: dict, path: str, sensors) -> dict:
  for sensor in sensors:
    for key in (f"{sensor}_mean", f"{sensor}_std"):
      if key not in stats:
        raise dataset_lib.DatasetError(f"{path}: field '{key}' is missing")
      values = np.atleast_1d(np.asarray(stats[key], np.float64))
      if not np.all(np.isfinite(values)):
        raise dataset_lib.DatasetError(f"{path}: field '{key}' is not finite")
      if key.endswith("std") and np.any(values <= 0):
        raise dataset_lib.DatasetError(f"{path}: field '{key}' must be positive, got {values}")
  return stats


def load_or_compute_stats(ds: dataset_lib.PairedDataset) -> dict:
  """Reads `cttp_stats.json` beside the dataset, computing it on first use."""
  path = os.path.join(ds.directory, STATS_FILE)
  if os.path.exists(path):
    try:
      with open(path) as f:
        stats = json.load(f)
    except json.JSONDecodeError as e:
      raise dataset_lib.DatasetError(f"{path}: corrupt statistics file ({e})") from e
    return _validate(stats, path, ds.sensor_names)
  stats = _validate(compute_stats(ds), path, ds.sensor_names)
  io_util.write_json_atomic(path, stats)
  return stats
