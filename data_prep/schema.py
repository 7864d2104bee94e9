"""The one feature schema shared by the simulated and the real TFDS datasets.

One example per finger of each grasp. Field names are read by
`cttp_jax.data` from the built dataset's own metadata, so readers need no
builder import.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import tensorflow_datasets as tfds

from data_prep import pose as pose_lib
from data_prep import records
from data_prep import sensors as sensors_lib

# Quaternion fields of raw_pose besides each sensor's own `<sensor>_tr_quat`.
FRAME_QUAT_FIELDS = ("finger_tr_quat", "tool_tr_quat", "grasp_frame_quat")


def _sensor_features(name: str, shape: tuple[int, int]) -> dict[str, tfds.features.FeatureConnector]:
  """A sensor's frame and reference, stored as its kind needs (data_prep/sensors.py)."""
  spec = sensors_lib.get(name)
  if spec.kind == "depth":
    # Raw bytes, not a list of floats: the same values, serialised and read far faster.
    make = lambda doc: tfds.features.Tensor(shape=tuple(shape), dtype=np.float32, doc=doc,
                                            encoding=tfds.features.Encoding.BYTES)
    return {name: make(spec.description),
            spec.reference_key: make(f"{spec.title} unpressed reference depth (m).")}
  make = lambda doc: tfds.features.Image(shape=tuple(shape) + (3,), encoding_format="png", doc=doc)
  return {name: make(f"{spec.description} In contact."),
          spec.reference_key: make(f"{spec.title} RGB frame unpressed.")}


def features(tool_names: Sequence[str], sensor_shapes: Mapping[str, tuple[int, int]]
             ) -> tfds.features.FeaturesDict:
  """The schema for sensors {name: raw (H, W)}, e.g. {'bubble': ..., 'gelslim': ...}."""
  f32 = np.float32
  sensor_fields = {}
  for name, shape in sensor_shapes.items():
    sensor_fields.update(_sensor_features(name, shape))
  quats = tuple(f"{name}_tr_quat" for name in sensor_shapes) + FRAME_QUAT_FIELDS
  return tfds.features.FeaturesDict({
      **sensor_fields,
      "tool": tfds.features.ClassLabel(names=list(tool_names)),
      "finger": tfds.features.ClassLabel(names=list(records.FINGER_NAMES)),
      "grasp_id": tfds.features.Scalar(dtype=np.int32, doc="Grasp index within its tool."),
      "pose": tfds.features.FeaturesDict(
          {k: tfds.features.Scalar(dtype=f32) for k in pose_lib.POSE_FIELDS},
          doc="Object-in-grasp in-hand pose: y, z in mm, theta in degrees."),
      "raw_pose": tfds.features.FeaturesDict({
          "theta_rad": tfds.features.Scalar(dtype=f32),
          "x_m": tfds.features.Scalar(dtype=f32),
          "y_m": tfds.features.Scalar(dtype=f32),
          **{k: tfds.features.Tensor(shape=(7,), dtype=f32) for k in quats},
      }, doc="Raw recorded poses: xyz then quaternion (x, y, z, w)."),
  })
