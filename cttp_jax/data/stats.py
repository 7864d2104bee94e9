"""Normalisation statistics, computed on the train split and stored beside it.

The authors normalise the Bubble imprint with one mean/std and the GelSlim
difference image per channel. We compute the same quantities on whatever
dataset is used (real or simulated) and store them as `cttp_stats.json` in the
dataset's version directory, written atomically. The builders write that file
at build time (data_prep/norm_stats.py, in this format); this module reads it,
and computes it for a dataset built without it.
"""

from __future__ import annotations

import json
import os

import numpy as np
from tqdm import tqdm

from cttp_jax import io_util
from cttp_jax.data import dataset as dataset_lib

STATS_FILE = "cttp_stats.json"
STATS_VERSION = 1


def gelslim_diff(frame: np.ndarray, reference: np.ndarray) -> np.ndarray:
  """The GelSlim signal: (frame - reference) / 255, float32 (H, W, 3)."""
  return (frame.astype(np.float32) - reference.astype(np.float32)) * np.float32(1 / 255)


def compute_stats(ds: dataset_lib.PairedDataset, split: str = "train",
                  max_examples: int = 2000) -> dict:
  """Mean/std of the Bubble imprint and the per-channel GelSlim diff.

  Uses up to `max_examples` evenly spaced examples (deterministic); sums are in
  float64 so the figures do not depend on the order.
  """
  source = ds.source(split)
  n = len(source)
  if n == 0:
    raise dataset_lib.DatasetError(f"{ds.directory}: split {split!r} is empty")
  indices = np.unique(np.linspace(0, n - 1, min(n, max_examples)).astype(int))
  b_sum = b_sq = 0.0
  g_sum = np.zeros(3)
  g_sq = np.zeros(3)
  b_count = g_count = 0
  for i in tqdm(indices, desc=f"normalisation stats ({split})", leave=False):
    ex = source[int(i)]
    bubble = ex["bubble"].astype(np.float64)
    diff = gelslim_diff(ex["gelslim"], ex["gelslim_ref"]).astype(np.float64)
    b_sum += bubble.sum()
    b_sq += (bubble * bubble).sum()
    b_count += bubble.size
    g_sum += diff.sum(axis=(0, 1))
    g_sq += (diff * diff).sum(axis=(0, 1))
    g_count += diff.shape[0] * diff.shape[1]
  b_mean = b_sum / b_count
  g_mean = g_sum / g_count
  return {
      "version": STATS_VERSION,
      "split": split,
      "num_examples": int(len(indices)),
      "bubble_mean": float(b_mean),
      "bubble_std": float(np.sqrt(max(b_sq / b_count - b_mean**2, 0.0))),
      "gelslim_mean": [float(x) for x in g_mean],
      "gelslim_std": [float(x) for x in np.sqrt(np.maximum(g_sq / g_count - g_mean**2, 0.0))],
  }


def _validate(stats: dict, path: str) -> dict:
  for key in ("bubble_mean", "bubble_std", "gelslim_mean", "gelslim_std"):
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
    return _validate(stats, path)
  stats = _validate(compute_stats(ds), path)
  io_util.write_json_atomic(path, stats)
  return stats
