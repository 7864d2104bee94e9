"""Per-example preprocessing, exactly as the authors did (docs/paper_settings.md §2).

  * Bubble: imprint, resized, normalised with the train split's mean/std, then
    repeated to 3 channels (so one encoder can take both sensors).
  * GelSlim: the difference image (frame - reference) / 255, rotated by 180
    degrees into the Bubble's frame, resized, normalised per channel.
Pure numpy + OpenCV; runs inside grain workers.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import cv2
import grain
import numpy as np

from cttp_jax import names
from cttp_jax.data import stats as stats_lib

POSE_KEYS = names.POSE_FIELDS
RUN_FILE = "preprocessing.json"  # describe()'s record, written into each run's workdir.
DESCRIPTION_VERSION = 1


def _resize(image: np.ndarray, size: int) -> np.ndarray:
  h, w = image.shape[:2]
  if (h, w) == (size, size):
    return image
  # Area interpolation anti-aliases when shrinking; linear when enlarging.
  interp = cv2.INTER_AREA if size < min(h, w) else cv2.INTER_LINEAR
  return cv2.resize(image, (size, size), interpolation=interp)


@dataclasses.dataclass(frozen=True)
class Normalisation:
  bubble_mean: float
  bubble_std: float
  gelslim_mean: tuple[float, float, float]
  gelslim_std: tuple[float, float, float]

  @classmethod
  def from_stats(cls, stats: Mapping[str, Any]) -> "Normalisation":
    return cls(float(stats["bubble_mean"]), float(stats["bubble_std"]),
               tuple(stats["gelslim_mean"]), tuple(stats["gelslim_std"]))


def describe(norm: Normalisation, image_size: int, bubble_shape: tuple[int, int],
             gelslim_shape: tuple[int, int]) -> dict[str, Any]:
  """This module's preprocessing as JSON: what a run was trained on, so that
  raw frames (cttp_jax/inference.py) and exports (models/export.py) get the same."""
  return {
      "version": DESCRIPTION_VERSION,
      "image_size": int(image_size),
      "resize": "OpenCV INTER_AREA when shrinking, INTER_LINEAR when enlarging, to "
                "image_size x image_size",
      "layout": "NHWC float32 (JAX); NCHW for PyTorch: x.transpose(0, 3, 1, 2)",
      "bubble": {
          "raw_shape": [int(v) for v in bubble_shape],
          "input": "imprint = reference depth - depth, metres, (H, W)",
          "steps": ["resize", "(x - mean) / std", "repeat to 3 channels"],
          "mean": float(norm.bubble_mean), "std": float(norm.bubble_std),
          "channel_repeat": 3},
      "gelslim": {
          "raw_shape": [int(v) for v in gelslim_shape],
          "input": "RGB frame and its unpressed reference, 0..255, (H, W, 3)",
          "steps": ["(frame - reference) / 255", "rotate 180 degrees", "resize",
                    "(x - mean) / std per channel"],
          "rotate_degrees": 180,
          "mean": [float(v) for v in norm.gelslim_mean],
          "std": [float(v) for v in norm.gelslim_std]},
  }


def normalisation_of(description: Mapping[str, Any]) -> Normalisation:
  """The Normalisation a describe() record holds."""
  b, g = description["bubble"], description["gelslim"]
  return Normalisation(float(b["mean"]), float(b["std"]), tuple(g["mean"]), tuple(g["std"]))


def preprocess_bubble(imprint: np.ndarray, size: int, norm: Normalisation) -> np.ndarray:
  x = _resize(imprint.astype(np.float32), size)
  x = (x - np.float32(norm.bubble_mean)) * np.float32(1 / norm.bubble_std)
  return np.repeat(x[..., None], 3, axis=-1)


def preprocess_gelslim(frame: np.ndarray, reference: np.ndarray, size: int,
                       norm: Normalisation) -> np.ndarray:
  diff = stats_lib.gelslim_diff(frame, reference)[::-1, ::-1]  # Into the Bubble's frame.
  x = _resize(np.ascontiguousarray(diff), size)
  mean = np.asarray(norm.gelslim_mean, np.float32)
  return (x - mean) * (1 / np.asarray(norm.gelslim_std, np.float32))


@dataclasses.dataclass(frozen=True)
class Preprocess(grain.transforms.Map):
  """Decoded TFDS example -> model inputs and labels."""
  image_size: int
  norm: Normalisation

  def map(self, example: Mapping[str, Any]) -> dict[str, np.ndarray]:
    pose = example["pose"]
    return {
        "bubble": preprocess_bubble(example["bubble"], self.image_size, self.norm),
        "gelslim": preprocess_gelslim(example["gelslim"], example["gelslim_ref"],
                                      self.image_size, self.norm),
        "tool": np.int32(example["tool"]),
        "finger": np.int32(example["finger"]),
        "grasp_id": np.int32(example["grasp_id"]),
        "pose": np.array([pose[k] for k in POSE_KEYS], np.float32),
    }


@dataclasses.dataclass(frozen=True)
class PairedAugment(grain.transforms.RandomMap):
  """The same random flip and rot90 for both sensors, so pairs stay aligned.

  Only for contrastive pretraining: it does not update the pose labels.
  """

  def random_map(self, example: dict[str, np.ndarray], rng: np.random.Generator):
    k, flip = int(rng.integers(4)), bool(rng.integers(2))
    out = dict(example)
    for key in names.SENSORS:
      x = np.rot90(example[key], k, axes=(0, 1))
      out[key] = np.ascontiguousarray(x[:, ::-1] if flip else x)
    return out
