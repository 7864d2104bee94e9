"""The one feature schema shared by the simulated and the real TFDS datasets.

One example per finger of each grasp. Field names are read by
`cttp_jax.data` from the built dataset's own metadata, so readers need no
builder import.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import tensorflow_datasets as tfds

from data_prep import pose as pose_lib
from data_prep import records

QUAT_FIELDS = ("bubble_tr_quat", "gelslim_tr_quat", "finger_tr_quat", "tool_tr_quat",
               "grasp_frame_quat")


def features(tool_names: Sequence[str], bubble_shape: tuple[int, int],
             gelslim_shape: tuple[int, int]) -> tfds.features.FeaturesDict:
  f32 = np.float32
  return tfds.features.FeaturesDict({
      "bubble": tfds.features.Tensor(shape=bubble_shape, dtype=f32,
                                     doc="Soft Bubble imprint: reference minus contact depth (m)."),
      "bubble_ref": tfds.features.Tensor(shape=bubble_shape, dtype=f32,
                                         doc="Soft Bubble unpressed reference depth (m)."),
      "gelslim": tfds.features.Image(shape=gelslim_shape + (3,), encoding_format="png",
                                     doc="GelSlim RGB frame in contact."),
      "gelslim_ref": tfds.features.Image(shape=gelslim_shape + (3,), encoding_format="png",
                                         doc="GelSlim RGB frame unpressed."),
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
          **{k: tfds.features.Tensor(shape=(7,), dtype=f32) for k in QUAT_FIELDS},
      }, doc="Raw recorded poses: xyz then quaternion (x, y, z, w)."),
  })
