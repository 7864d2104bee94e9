"""Contact geometry shared by both simulated sensors.

Both sensors of a finger image the same contact, so they are rendered from one
function: the tool face sampled on a sensor's pixel grid. Image coordinates are
(u, v) in mm from the grasp centre, u to the right and v down; a sensor's
centre may sit away from it (see bubble.BubbleParams.centre_mm). The right
finger's image maps the grasp frame's y -> u and z -> -v, so the handle's tip
(+t) points to the top of the image.

The left finger looks at the handle's other face from the opposite side, which
alone would mirror its image in u; its sensors are also mounted rotated 180
degrees about their viewing axis, so its image is the right finger's flipped
in v instead (y -> u, z -> v). Both fingers' real Bubble frames show the
pressed body on the same side of the edge (MMintLab/CTTP,
tests/distinct_data_vis/bubbles_imgs_spatial_diff_{left,right}.png), which a
mirror would not.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from data_prep.simulator import tools as tools_lib

FINGERS = ("right", "left")


@dataclasses.dataclass(frozen=True)
class SensorGrid:
  """A sensor's pixel grid: `shape` (rows, cols) at `pitch_mm` per pixel."""
  shape: tuple[int, int]
  pitch_mm: float

  def __post_init__(self):
    rows, cols = self.shape
    if rows <= 0 or cols <= 0 or self.pitch_mm <= 0:
      raise ValueError(f"SensorGrid needs positive shape and pitch, got {self}")

  @property
  def extent_mm(self) -> tuple[float, float]:
    return self.shape[0] * self.pitch_mm, self.shape[1] * self.pitch_mm

  def coords(self) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) in mm at pixel centres, each of shape `shape` (cached)."""
    return _grid_coords(self.shape, self.pitch_mm)


@functools.lru_cache(maxsize=16)
def _grid_coords(shape, pitch):
  rows, cols = shape
  u = (np.arange(cols, dtype=np.float32) - (cols - 1) / 2) * pitch
  v = (np.arange(rows, dtype=np.float32) - (rows - 1) / 2) * pitch
  uu, vv = np.meshgrid(u, v)
  uu.setflags(write=False)
  vv.setflags(write=False)
  return uu, vv


@dataclasses.dataclass(frozen=True)
class Contact:
  """Where the tool sits on one finger: in-hand pose in mm / degrees."""
  tool: tools_lib.Tool
  y_mm: float
  z_mm: float
  theta_deg: float
  finger: int  # 0 = right, 1 = left.
  # How far the face pivots on its grasped edge, away from the sensor (deg).
  tilt_deg: float = 0.0


def face_on_grid(contact: Contact, grid: SensorGrid,
                 centre_mm: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
  """Samples the tool face's relief (mm) and footprint on a sensor grid whose
  centre lies at `centre_mm` = (u, v) from the grasp centre, in image axes."""
  u, v = grid.coords()
  u, v = u + np.float32(centre_mm[0]), v + np.float32(centre_mm[1])
  y = u
  z = v if contact.finger == 1 else -v
  a = np.radians(contact.theta_deg)
  c, s = np.float32(np.cos(a)), np.float32(np.sin(a))
  dy, dz = y - np.float32(contact.y_mm), z - np.float32(contact.z_mm)
  # Grasp frame -> face frame is the inverse rotation R(-theta).
  face_s = c * dy + s * dz
  face_t = -s * dy + c * dz
  return tools_lib.face_relief(contact.tool, face_s, face_t, contact.tilt_deg)
