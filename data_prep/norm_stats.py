"""The train split's normalisation statistics, computed when a dataset is built.

Written as `cttp_stats.json` in the dataset's version directory, in the format
`cttp_jax.data.stats` reads (which computes the same file itself for a dataset
built without it). The authors normalise the Bubble imprint with one mean/std
and the GelSlim difference `(frame - reference) / 255` per channel
(docs/paper_settings.md §1); any further sensor by its kind (data_prep/sensors.py). Means and variances are merged chunk by chunk
(Chan et al.'s pairwise update) in float64, so no sum of squares loses
precision.
"""

from __future__ import annotations

import json
import os
from typing import Iterable, Mapping, Sequence

import numpy as np
import tensorflow_datasets as tfds

from data_prep import data_warnings
from data_prep import files
from data_prep import sensors as sensors_lib

STATS_FILE = "cttp_stats.json"
STATS_VERSION = 1
SPLIT = "train"
MAX_EXAMPLES = 2000  # Evenly spaced examples of the split, as cttp_jax.data.stats takes.
CHUNK = 16  # Examples per chunk: bounds memory at full resolution.
# The published statistics (docs/paper_settings.md §1, the authors' config).
PUBLISHED = {
    "bubble_mean": (0.0048,),
    "bubble_std": (0.0047,),
    "gelslim_mean": (-0.0107, -0.0063, -0.0087),
    "gelslim_std": (0.0687, 0.0428, 0.0576),
}
PUBLISHED_TOLERANCE = 0.10  # Relative difference that draws a warning.
_CHANNELS = "RGB"


class _Moments:
  """Count, mean and sum of squared deviations per column, merged by chunks."""

  def __init__(self, columns: int):
    self.count = 0
    self.mean = np.zeros(columns)
    self.m2 = np.zeros(columns)

  def add(self, values: np.ndarray) -> None:
    """values: (rows, columns) float64."""
    n_b = values.shape[0]
    mean_b = values.mean(axis=0)
    m2_b = ((values - mean_b) ** 2).sum(axis=0)
    n = self.count + n_b
    delta = mean_b - self.mean
    self.mean = self.mean + delta * (n_b / n)
    self.m2 = self.m2 + m2_b + delta**2 * (self.count * n_b / n)
    self.count = n

  @property
  def std(self) -> np.ndarray:
    return np.sqrt(self.m2 / self.count)


def example_indices(num_examples: int, max_examples: int = MAX_EXAMPLES) -> np.ndarray:
  """The examples the statistics use: all, or `max_examples` evenly spaced."""
  return np.unique(np.linspace(0, num_examples - 1, min(num_examples, max_examples)).astype(int))


def _chunks(source, indices: np.ndarray) -> Iterable[list]:
  for start in range(0, len(indices), CHUNK):
    yield [source[int(i)] for i in indices[start:start + CHUNK]]


def _signal(spec: sensors_lib.SensorSpec, example) -> np.ndarray:
  """(pixels, channels) float64 of the quantity a sensor's statistics describe."""
  frame = np.asarray(example[spec.name], np.float64)
  if spec.kind == "depth":
    return frame.reshape(-1, 1)
  return ((frame - example[spec.reference_key]) / 255).reshape(-1, 3)


def compute_stats(source, split: str = SPLIT,
                  sensors: Sequence[str] = sensors_lib.TOUCH2TOUCH) -> dict:
  """Statistics of a random-access source of decoded examples (numpy): for each
  sensor `<name>_mean` and `<name>_std`, one value for a depth sensor, one per
  channel for an RGB one."""
  if len(source) == 0:
    raise ValueError(f"split {split!r} is empty; no normalisation statistics")
  indices = example_indices(len(source))
  specs = [sensors_lib.get(name) for name in sensors]
  moments = {spec.name: _Moments(spec.channels) for spec in specs}
  for examples in _chunks(source, indices):
    for spec in specs:
      moments[spec.name].add(np.concatenate([_signal(spec, e) for e in examples]))
  out = {"version": STATS_VERSION, "split": split, "num_examples": int(len(indices))}
  for spec in specs:
    m = moments[spec.name]
    scalar = spec.channels == 1
    out[f"{spec.name}_mean"] = float(m.mean[0]) if scalar else [float(x) for x in m.mean]
    out[f"{spec.name}_std"] = float(m.std[0]) if scalar else [float(x) for x in m.std]
  return out


def _read(path: str) -> dict | None:
  try:
    with open(path) as f:
      return json.load(f)
  except (OSError, json.JSONDecodeError):
    return None


def ensure_stats(data_path: str) -> tuple[dict | None, bool]:
  """(statistics, computed now) for a built dataset: read from `cttp_stats.json`,
  or computed from its train split and written there. (None, False) when the
  dataset has no train split or is not random-access (TFRecord)."""
  data_path = os.fspath(data_path)
  path = os.path.join(data_path, STATS_FILE)
  stats = _read(path)
  if stats is not None:
    return stats, False
  builder = tfds.builder_from_directory(data_path)
  if SPLIT not in builder.info.splits:
    data_warnings.warn(f"{data_path} has no {SPLIT} split; no normalisation statistics written")
    return None, False
  if builder.info.file_format != tfds.core.FileFormat.ARRAY_RECORD:
    return None, False  # The statistics need random access; cttp_jax reads array_record only.
  sensors = [entry["name"] for entry in (builder.info.metadata or {}).get(
      "sensors", [{"name": n} for n in sensors_lib.TOUCH2TOUCH])]
  stats = compute_stats(builder.as_data_source(SPLIT), sensors=sensors)
  files.write_json_atomic(path, stats)
  return stats, True


def differences_from_published(stats: Mapping, tolerance: float = PUBLISHED_TOLERANCE
                               ) -> list[str]:
  """One line per statistic more than `tolerance` (relative) from the published value."""
  lines = []
  for key, published in PUBLISHED.items():
    ours = np.atleast_1d(np.asarray(stats[key], np.float64))
    for channel, (value, reference) in enumerate(zip(ours, published)):
      name = key if len(published) == 1 else f"{key}[{channel}] ({_CHANNELS[channel]})"
      off = abs(value - reference) / abs(reference)
      if off > tolerance:
        lines.append(f"{name} = {value:.4g}, published {reference:.4g} "
                     f"({off:.0%} off, more than {tolerance:.0%})")
  return lines


def warn_if_unlike_published(stats: Mapping, where: str) -> list[str]:
  """One warning naming each statistic that differs from the published one (the lab's
  files; simulated ones differ by design and are not compared: touch2touch builder)."""
  lines = differences_from_published(stats)
  if lines:
    data_warnings.warn(f"{where}: normalisation statistics unlike the published ones "
                       f"(docs/paper_settings.md §1): {'; '.join(lines)}; check the files' "
                       "units and format")
  return lines
