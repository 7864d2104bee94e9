"""Soft Bubble: a depth camera looking at an air-filled latex dome.

The imprint is the reference depth minus the contact depth (metres), so
positive means the membrane is pressed in. The model:
  * The unpressed membrane is a dome whose apex is the image centre, which
    sits right of the grasp centre (BubbleParams.centre_mm). The tool's face
    is pushed `press_mm` into it past the apex; held near its edge, the face
    pivots on it, so the imprint is deepest along the edge (a sharp boundary)
    and fades where the dome and the pivot take the face away (a soft one).
  * Membrane compliance: the thin latex cannot follow sharp relief, so the
    penetration is smoothed, and tension spreads part of it into a skirt
    beyond the contact (over the face's edge, too).
  * The bubble holds a fixed amount of air: what is pressed in bulges out
    elsewhere, giving slightly negative imprint away from the contact.
  * Depth-camera noise, mostly white per pixel.
"""

from __future__ import annotations

import dataclasses
import functools

import cv2
import numpy as np

from data_prep.simulator import contact as contact_lib
from data_prep.simulator import tools as tools_lib


@dataclasses.dataclass(frozen=True)
class BubbleParams:
  grid: contact_lib.SensorGrid = contact_lib.SensorGrid((140, 175), 0.5)
  # Where the Bubble's image centre (the dome's apex) lies from the grasp
  # centre, (u, v) mm per finger (right, left): the GelSlim, centred on the
  # grasp, sees the Bubble's view at the authors' alignment
  # (`spatially_aligned_images`, ../shared/reference/README.md).
  centre_mm: tuple[tuple[float, float], tuple[float, float]] = ((7.2, 1.5), (12.5, -0.2))
  dome_height_mm: float = 30.0
  dome_semi_axes_mm: tuple[float, float] = (48.0, 90.0)  # (rows / v, cols / u).
  camera_to_rim_mm: float = 60.0  # The camera sits inside, behind the dome.
  membrane_sigma_mm: float = 1.1
  # A pressurised membrane also deflects beyond the contact (tension): a skirt.
  deflection_share: float = 0.45
  deflection_sigma_mm: float = 4.0
  bulge_fraction: float = 0.06  # Share of pressed volume that bulges in view.
  noise_mm: float = 1.0
  correlated_noise_mm: float = 0.6
  correlated_noise_sigma_mm: float = 0.6


def dome_mm(params: BubbleParams) -> np.ndarray:
  return _dome(params.grid, params.dome_height_mm, params.dome_semi_axes_mm)


@functools.lru_cache(maxsize=8)
def _dome(grid, height, semi_axes):
  u, v = grid.coords()
  r2 = (v / semi_axes[0]) ** 2 + (u / semi_axes[1]) ** 2
  dome = height * np.sqrt(np.clip(1.0 - r2, 0.0, None))
  dome.setflags(write=False)
  return dome.astype(np.float32)


def _blur(x: np.ndarray, sigma_px: float) -> np.ndarray:
  return cv2.GaussianBlur(x, (0, 0), sigmaX=sigma_px, sigmaY=sigma_px,
                          borderType=cv2.BORDER_REPLICATE)


def _wide_blur(x: np.ndarray, sigma_px: float, factor: int = 4) -> np.ndarray:
  """A large-sigma blur computed on a coarse grid: the result is smooth at that
  scale anyway, and a full-resolution kernel of ~6 sigma is the costliest step."""
  rows, cols = x.shape
  if sigma_px < 2 * factor or min(rows, cols) < 8 * factor:
    return _blur(x, sigma_px)
  small = cv2.resize(x, (cols // factor, rows // factor), interpolation=cv2.INTER_AREA)
  return cv2.resize(_blur(small, sigma_px / factor), (cols, rows), interpolation=cv2.INTER_LINEAR)


def penetration_mm(contact: contact_lib.Contact, press_mm: float,
                   params: BubbleParams) -> np.ndarray:
  """Noise-free membrane indentation (mm) before compliance smoothing."""
  relief, inside = contact_lib.face_on_grid(contact, params.grid,
                                            params.centre_mm[contact.finger])
  dome = dome_mm(params)
  face_plane = params.dome_height_mm + tools_lib.max_relief(contact.tool) - press_mm
  return np.where(inside, np.maximum(dome + relief - face_plane, 0.0), 0.0).astype(np.float32)


def render(contact: contact_lib.Contact, press_mm: float, rng: np.random.Generator,
           params: BubbleParams = BubbleParams()) -> np.ndarray:
  """Returns the imprint (reference minus contact depth), float32 metres."""
  pitch = params.grid.pitch_mm
  pen = penetration_mm(contact, press_mm, params)
  share = params.deflection_share
  imprint = ((1 - share) * _blur(pen, params.membrane_sigma_mm / pitch)
             + share * _wide_blur(pen, params.deflection_sigma_mm / pitch))
  # Constant air volume: the displaced volume reappears as a gentle outward
  # bulge over the free membrane, weighted by how far it can move (the dome).
  dome = dome_mm(params)
  free = np.clip(1.0 - imprint / 0.5, 0.0, 1.0) * dome
  free_sum = float(free.sum())
  if free_sum > 0:
    imprint -= params.bulge_fraction * float(pen.sum()) / free_sum * free
  noise = rng.standard_normal(imprint.shape, dtype=np.float32) * params.noise_mm
  low = rng.standard_normal(imprint.shape, dtype=np.float32)
  low = _blur(low, params.correlated_noise_sigma_mm / pitch)
  low *= params.correlated_noise_mm / max(float(low.std()), 1e-6)
  imprint = imprint + noise + low
  return (imprint * 1e-3).astype(np.float32)


def reference_depth(rng: np.random.Generator, params: BubbleParams = BubbleParams()) -> np.ndarray:
  """The unpressed membrane's depth (float32 metres), averaged over many frames.

  Recorded once per session: the dome bulges away from the camera, so its
  apex is the farthest point.
  """
  dome = dome_mm(params)
  reference = params.camera_to_rim_mm + dome
  reference = reference + rng.standard_normal(dome.shape, dtype=np.float32) * (params.noise_mm / 4)
  return (reference * 1e-3).astype(np.float32)
