"""Per-example preprocessing, exactly as the authors did (docs/paper_settings.md §2).

Each sensor is preprocessed by its kind (data_prep/sensors.py):
  * depth (the Bubble): imprint, rotated into the Bubble's frame (a no-op for
    the Bubble itself), resized, normalised with the train split's mean/std,
    then repeated to 3 channels (so one encoder can take every sensor).
  * rgb_difference (the GelSlim, the DIGIT): the difference image
    (frame - reference) / 255, rotated into the Bubble's frame (180 degrees
    for the GelSlim, a quarter turn for the DIGIT), resized, normalised per channel.
Pure numpy + OpenCV; runs inside grain workers.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Sequence

import cv2
import grain
import numpy as np

from data_prep import pose as pose_lib
from cttp_jax.data import stats as stats_lib
from data_prep import sensors as sensors_lib

POSE_KEYS = pose_lib.POSE_FIELDS
RUN_FILE = "preprocessing.json"  # describe()'s record, written into each run's workdir.
# 2: one entry per sensor with its kind and rotation (version 1 records, two
# sensors without them, are still read).
DESCRIPTION_VERSION = 2


def _resize(image: np.ndarray, size: int) -> np.ndarray:
  h, w = image.shape[:2]
  if (h, w) == (size, size):
    return image
  # Area interpolation anti-aliases when shrinking; linear when enlarging.
  interp = cv2.INTER_AREA if size < min(h, w) else cv2.INTER_LINEAR
  return cv2.resize(image, (size, size), interpolation=interp)


@dataclasses.dataclass(frozen=True)
class SensorNormalisation:
  """A sensor's mean and std: one value for depth, one per channel for RGB."""
  mean: tuple[float, ...]
  std: tuple[float, ...]


@dataclasses.dataclass(frozen=True)
class Normalisation:
  """Per-sensor statistics; hashable, so it can be part of a grain transform."""
  sensors: tuple[tuple[str, SensorNormalisation], ...]

  def __getitem__(self, sensor: str) -> SensorNormalisation:
    for name, norm in self.sensors:
      if name == sensor:
        return norm
    raise KeyError(f"no normalisation statistics for sensor {sensor!r}; have "
                   f"{[n for n, _ in self.sensors]}")

  @classmethod
  def of(cls, **sensors: tuple[Sequence[float], Sequence[float]]) -> "Normalisation":
    """Normalisation.of(bubble=(mean, std), gelslim=((r, g, b), (r, g, b)))."""
    as_tuple = lambda v: tuple(float(x) for x in np.atleast_1d(v))
    return cls(tuple((name, SensorNormalisation(as_tuple(m), as_tuple(s)))
                     for name, (m, s) in sensors.items()))

  @classmethod
  def from_stats(cls, stats: Mapping[str, Any],
                 sensors: Sequence[str] = sensors_lib.TOUCH2TOUCH) -> "Normalisation":
    """From a cttp_stats.json dict: `<sensor>_mean` and `<sensor>_std` per sensor."""
    return cls.of(**{s: (stats[f"{s}_mean"], stats[f"{s}_std"]) for s in sensors})


def describe(norm: Normalisation, image_size: int,
             sensors: Sequence[sensors_lib.DatasetSensor]) -> dict[str, Any]:
  """This module's preprocessing as JSON: what a run was trained on, so that
  raw frames (cttp_jax/inference.py) and exports (models/export.py) get the same."""
  out: dict[str, Any] = {
      "version": DESCRIPTION_VERSION,
      "image_size": int(image_size),
      "resize": "OpenCV INTER_AREA when shrinking, INTER_LINEAR when enlarging, to "
                "image_size x image_size",
      "layout": "NHWC float32 (JAX); NCHW for PyTorch: x.transpose(0, 3, 1, 2)",
      "sensors": [s.name for s in sensors],
  }
  for sensor in sensors:
    spec, stats = sensor.spec, norm[sensor.name]
    rotate = [f"rotate {90 * spec.rotate_k} degrees counter-clockwise"] if spec.rotate_k else []
    entry = {"kind": spec.kind, "raw_shape": [int(v) for v in sensor.shape],
             "rotate_k": spec.rotate_k, "rotate_degrees": 90 * spec.rotate_k}
    if spec.kind == "depth":
      entry.update(input="imprint = reference depth - depth, metres, (H, W)",
                   steps=rotate + ["resize", "(x - mean) / std", "repeat to 3 channels"],
                   mean=stats.mean[0], std=stats.std[0], channel_repeat=3)
    else:
      entry.update(input="RGB frame and its unpressed reference, 0..255, (H, W, 3)",
                   steps=["(frame - reference) / 255"] + rotate +
                   ["resize", "(x - mean) / std per channel"],
                   mean=list(stats.mean), std=list(stats.std))
    out[sensor.name] = entry
  return out


def described_sensors(description: Mapping[str, Any]) -> tuple[sensors_lib.DatasetSensor, ...]:
  """The sensors a describe() record holds (version 1: the Bubble and the GelSlim)."""
  names_ = description.get("sensors", sensors_lib.TOUCH2TOUCH)
  return tuple(sensors_lib.DatasetSensor(sensors_lib.get(n),
                                         tuple(description[n]["raw_shape"])) for n in names_)


def normalisation_of(description: Mapping[str, Any]) -> Normalisation:
  """The Normalisation a describe() record holds."""
  return Normalisation.of(**{s.name: (description[s.name]["mean"], description[s.name]["std"])
                             for s in described_sensors(description)})


def _rotated(x: np.ndarray, k: int) -> np.ndarray:
  return np.ascontiguousarray(np.rot90(x, k, axes=(0, 1))) if k % 4 else x


def preprocess_depth(imprint: np.ndarray, size: int, norm: SensorNormalisation,
                     rotate_k: int = 0) -> np.ndarray:
  x = _resize(_rotated(imprint.astype(np.float32), rotate_k), size)
  x = (x - np.float32(norm.mean[0])) * np.float32(1 / norm.std[0])
  return np.repeat(x[..., None], 3, axis=-1)


def preprocess_rgb_difference(frame: np.ndarray, reference: np.ndarray, size: int,
                              norm: SensorNormalisation, rotate_k: int) -> np.ndarray:
  diff = _rotated(stats_lib.rgb_difference(frame, reference), rotate_k)
  x = _resize(diff, size)
  mean = np.asarray(norm.mean, np.float32)
  return (x - mean) * (1 / np.asarray(norm.std, np.float32))


def preprocess_sensor(spec: sensors_lib.SensorSpec, frame: np.ndarray,
                      reference: np.ndarray | None, size: int, norm: Normalisation) -> np.ndarray:
  """One sensor's model input (size, size, 3) float32 from its raw frame."""
  if spec.kind == "depth":
    return preprocess_depth(frame, size, norm[spec.name], spec.rotate_k)
  return preprocess_rgb_difference(frame, reference, size, norm[spec.name], spec.rotate_k)


@dataclasses.dataclass(frozen=True)
class Preprocess(grain.transforms.Map):
  """Decoded TFDS example -> model inputs (one per sensor of `sensors`) and labels."""
  image_size: int
  norm: Normalisation
  sensors: tuple[str, ...] = sensors_lib.TOUCH2TOUCH

  def map(self, example: Mapping[str, Any]) -> dict[str, np.ndarray]:
    pose = example["pose"]
    out = {}
    for name in self.sensors:
      spec = sensors_lib.get(name)
      out[name] = preprocess_sensor(spec, example[name], example.get(spec.reference_key),
                                    self.image_size, self.norm)
    return {
        **out,
        "tool": np.int32(example["tool"]),
        "finger": np.int32(example["finger"]),
        "grasp_id": np.int32(example["grasp_id"]),
        "pose": np.array([pose[k] for k in POSE_KEYS], np.float32),
    }


@dataclasses.dataclass(frozen=True)
class PairedAugment(grain.transforms.RandomMap):
  """The same random flip and rot90 for every sensor, so pairs stay aligned.

  Only for contrastive pretraining: it does not update the pose labels.
  """

  def random_map(self, example: dict[str, np.ndarray], rng: np.random.Generator):
    k, flip = int(rng.integers(4)), bool(rng.integers(2))
    out = dict(example)
    for key in [k for k in example if k in sensors_lib.REGISTRY]:
      x = np.rot90(example[key], k, axes=(0, 1))
      out[key] = np.ascontiguousarray(x[:, ::-1] if flip else x)
    return out


# Ranges config.data.view_augment accepts: the largest shift (a share of the image
# side), rotation (degrees either way) and scale change (a share, either way).
VIEW_AUGMENT_RANGES = {"shift": (0.0, 0.5), "rotate_deg": (0.0, 180.0), "scale": (0.0, 0.5)}


def check_view_augment(c: Mapping[str, float] | None) -> dict[str, float]:
  """config.data.view_augment as floats; raises ValueError naming a key out of range."""
  c = dict(c or {})
  unknown = sorted(set(c) - set(VIEW_AUGMENT_RANGES))
  if unknown:
    raise ValueError(f"config.data.view_augment has unknown keys {unknown}; known: "
                     f"{sorted(VIEW_AUGMENT_RANGES)}")
  out = {}
  for key, (low, high) in VIEW_AUGMENT_RANGES.items():
    value = c.get(key, 0.0)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
      raise ValueError(f"config.data.view_augment.{key} must be a number in [{low}, {high}], "
                       f"got {value!r}")
    out[key] = float(value)
  return out


def view_transform(size: int, shift: tuple[float, float], rotate_deg: float,
                   scale: float) -> np.ndarray:
  """The 2x3 affine matrix (OpenCV's) that rotates by `rotate_deg` and scales by
  `scale` about the image centre, then shifts by `shift` (a share of the side, x, y)."""
  centre = ((size - 1) / 2.0, (size - 1) / 2.0)
  m = cv2.getRotationMatrix2D(centre, rotate_deg, scale)
  m[:, 2] += np.asarray(shift, np.float64) * size
  return m


@dataclasses.dataclass(frozen=True)
class IndependentViewAugment(grain.transforms.RandomMap):
  """A random shift, rotation and scale drawn separately for each sensor's view of a
  pair (InfoMin: Tian et al. 2020), so the two views no longer agree exactly on the
  edge's pose and the loss must match them by what else they share.

  Each sensor gets shift ~ U(-shift, shift) per axis (a share of the side), rotation
  ~ U(-rotate_deg, rotate_deg) and scale 1 + U(-scale, scale); bilinear, the border
  filled with 0 (the normalised mean). Labels (pose) are untouched: pretraining only.
  """
  shift: float = 0.0
  rotate_deg: float = 0.0
  scale: float = 0.0

  def random_map(self, example: dict[str, np.ndarray], rng: np.random.Generator):
    out = dict(example)
    for key in [k for k in example if k in sensors_lib.REGISTRY]:
      x = example[key]
      dx, dy = rng.uniform(-self.shift, self.shift, 2) if self.shift else (0.0, 0.0)
      angle = rng.uniform(-self.rotate_deg, self.rotate_deg) if self.rotate_deg else 0.0
      factor = 1.0 + (rng.uniform(-self.scale, self.scale) if self.scale else 0.0)
      m = view_transform(x.shape[0], (dx, dy), angle, factor)
      out[key] = cv2.warpAffine(x, m, (x.shape[1], x.shape[0]), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0).astype(
                                    np.float32).reshape(x.shape)
    return out
