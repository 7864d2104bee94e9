"""Grasp pose conventions shared by the real and the simulated datasets.

Both sensors store the grasp once per grasp as scalars `theta` (radians, a
rotation about the grasp-frame x axis) and `x`, `y` (metres). Following the
authors, the in-hand SE(2) pose used as a label is the *object-in-grasp* pose:
the stored values give the grasp in the object frame with y = -x and z = -y,
and the label is its inverse. Labels are reported in mm and degrees.
"""

from __future__ import annotations

import numpy as np

POSE_FIELDS = ("y_mm", "z_mm", "theta_deg")


def _rot2(angle: float) -> np.ndarray:
  c, s = np.cos(angle), np.sin(angle)
  return np.array([[c, -s], [s, c]])


def inhand_pose_from_raw(theta: float, x: float, y: float) -> dict[str, float]:
  """Stored (theta [rad], x [m], y [m]) -> object-in-grasp (y_mm, z_mm, theta_deg)."""
  # Grasp in object frame: rotation theta, translation (-x, -y). Its inverse has
  # rotation -theta and translation -R(-theta) @ (-x, -y) = R(-theta) @ (x, y).
  y_obj, z_obj = _rot2(-theta) @ np.array([x, y])
  return {
      "y_mm": float(y_obj * 1e3),
      "z_mm": float(z_obj * 1e3),
      "theta_deg": float(np.degrees(-theta)),
  }


def raw_from_inhand_pose(y_mm: float, z_mm: float, theta_deg: float) -> dict[str, float]:
  """Inverse of `inhand_pose_from_raw`, used by the simulator to store raw labels."""
  theta = -np.radians(theta_deg)
  x, y = _rot2(theta) @ np.array([y_mm, z_mm]) * 1e-3
  return {"theta": float(theta), "x": float(x), "y": float(y)}


def quat_about_x(angle: float) -> np.ndarray:
  """Quaternion in (x, y, z, w) order for a rotation of `angle` rad about x."""
  return np.array([np.sin(angle / 2), 0.0, 0.0, np.cos(angle / 2)])


def quat_multiply(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
  """Hamilton product q1 * q2, both in (x, y, z, w) order."""
  x1, y1, z1, w1 = q1
  x2, y2, z2, w2 = q2
  return np.array([
      w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
      w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
      w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
  ])


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
  """Rotates 3-vector v by the unit quaternion q (x, y, z, w)."""
  qv = np.concatenate([v, [0.0]])
  conj = np.array([-q[0], -q[1], -q[2], q[3]])
  return quat_multiply(quat_multiply(q, qv), conj)[:3]


def compose(pose_a: np.ndarray, pose_b: np.ndarray) -> np.ndarray:
  """Composes 7-vector poses (xyz, quat xyzw): returns a * b."""
  pos = pose_a[:3] + quat_rotate(pose_a[3:], pose_b[:3])
  quat = quat_multiply(pose_a[3:], pose_b[3:])
  return np.concatenate([pos, quat / np.linalg.norm(quat)])
