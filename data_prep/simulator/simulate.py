"""Simulated grasps, written in exactly the real Touch2Touch record format.

`simulate_grasp` returns the same two dicts that the lab's Bubble and GelSlim
`.pt` files hold (docs/paper_settings.md §1: keys, shapes (finger, channel, H, W), units),
so one conversion path (`data_prep/records.py`) serves real and simulated data.

Each grasp is a pose on a grid like the real one: `NUM_ANGLES` angles times
`num_positions` in-hand positions. As on the real rig, the two sensors were
recorded in separate grasps at the same commanded pose, so each capture has its
own small pose error and its own squeeze depth.

A config may add a third sensor, a DIGIT (`SimConfig.digit`, presets `*3`):
`render_finger` then also renders its capture, from its own random streams,
so the Bubble and GelSlim images are the same with or without it. The record
format (`simulate_grasp`) stays the real two-sensor one.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from data_prep import pose as pose_lib
from data_prep.simulator import bubble as bubble_lib
from data_prep.simulator import contact as contact_lib
from data_prep.simulator import digit as digit_lib
from data_prep.simulator import gelslim as gelslim_lib
from data_prep.simulator import tools as tools_lib

NUM_ANGLES = 21
GRASP_FRAME_WORLD = np.array([0.55, 0.0, 0.25, 0.0, 0.0, 0.0, 1.0])
FINGER_GAP_M = 0.03


@dataclasses.dataclass(frozen=True)
class SimConfig:
  num_positions: int = 64  # Real data: 64, so 21 x 64 = 1344 grasps per tool.
  theta_range_deg: float = 30.0  # Angles span [-range, +range].
  y_range_mm: float = 5.0
  z_range_mm: float = 5.0
  bubble_press_mm: float = 18.0
  bubble_press_jitter: float = 0.12  # Relative std of the squeeze depth.
  gelslim_press_mm: float = 1.0
  gelslim_press_jitter: float = 0.15
  # Held near its edge, the handle pivots on it; the soft Bubble lets it turn
  # much further than the stiff GelSlim (deg, mean and std per capture).
  bubble_tilt_deg: tuple[float, float] = (6.0, 2.0)
  gelslim_tilt_deg: tuple[float, float] = (2.0, 1.0)
  # The DIGIT's thicker, softer gel takes a deeper squeeze and lets the handle
  # pivot further than the GelSlim's (used only when `digit` is set).
  digit_press_mm: float = 1.3
  digit_press_jitter: float = 0.2
  digit_tilt_deg: tuple[float, float] = (3.0, 1.5)
  # Ridge height and groove depth times this (tools.Tool.relief_scale): 1 for
  # the printed tools, other values only in sensitivity presets.
  relief_scale: float = 1.0
  capture_pose_jitter_mm: float = 0.25  # Robot repeatability between recordings.
  capture_pose_jitter_deg: float = 0.3
  bubble: bubble_lib.BubbleParams = bubble_lib.BubbleParams()
  gelslim: gelslim_lib.GelSlimParams = gelslim_lib.GelSlimParams()
  digit: digit_lib.DigitParams | None = None  # None: the two real sensors only.
  seed: int = 0

  def __post_init__(self):
    if self.num_positions <= 0:
      raise ValueError(f"num_positions must be positive, got {self.num_positions}")
    if self.relief_scale <= 0:
      raise ValueError(f"relief_scale must be positive, got {self.relief_scale}")

  @property
  def num_grasps(self) -> int:
    return NUM_ANGLES * self.num_positions


def position_grid(num_positions: int) -> tuple[int, int]:
  """Factor the positions into the most square (rows along y, cols along z) grid."""
  ny = max(d for d in range(1, int(np.sqrt(num_positions)) + 1) if num_positions % d == 0)
  return ny, num_positions // ny


def commanded_pose(config: SimConfig, grasp_index: int) -> dict[str, float]:
  """In-hand pose of grasp `grasp_index`: the robot sweeps all angles at one
  position before moving to the next position."""
  if not 0 <= grasp_index < config.num_grasps:
    raise ValueError(f"grasp_index {grasp_index} outside [0, {config.num_grasps})")
  angle_index, position_index = grasp_index % NUM_ANGLES, grasp_index // NUM_ANGLES
  ny, nz = position_grid(config.num_positions)
  iy, iz = divmod(position_index, nz)
  lin = lambda i, n, r: 0.0 if n == 1 else -r + 2 * r * i / (n - 1)
  return {
      "y_mm": lin(iy, ny, config.y_range_mm),
      "z_mm": lin(iz, nz, config.z_range_mm),
      "theta_deg": lin(angle_index, NUM_ANGLES, config.theta_range_deg),
  }


def _frames(pose: dict[str, float]) -> dict[str, np.ndarray]:
  """World poses (xyz + quat xyzw) of the grasp frame, tool, fingers, sensors."""
  tool_in_grasp = np.concatenate([[0.0, pose["y_mm"] * 1e-3, pose["z_mm"] * 1e-3],
                                  pose_lib.quat_about_x(np.radians(pose["theta_deg"]))])
  fingers = []
  for side in (+1, -1):  # Right finger at +x; the left one faces it, turned about z.
    quat = np.array([0.0, 0.0, 0.0, 1.0]) if side > 0 else np.array([0.0, 0.0, 1.0, 0.0])
    fingers.append(pose_lib.compose(
        GRASP_FRAME_WORLD, np.concatenate([[side * FINGER_GAP_M / 2, 0.0, 0.0], quat])))
  # The left finger's sensors are mounted turned 180 degrees about their viewing
  # axis (the finger's x), see contact.py.
  mounts = (np.array([0.0, 0.0, 0.0, 1.0]), pose_lib.quat_about_x(np.pi))
  sensors = lambda dz: np.stack([pose_lib.compose(f, np.concatenate([[0.0, 0.0, dz], q]))
                                 for f, q in zip(fingers, mounts)])
  return {
      "grasp_frame_quat": GRASP_FRAME_WORLD.copy(),
      "tool_tr_quat": pose_lib.compose(GRASP_FRAME_WORLD, tool_in_grasp),
      "finger_tr_quat": np.stack(fingers),
      "bubbles_tr_quat": sensors(0.045),
      "gelslim_tr_quat": sensors(0.035),
      "digit_tr_quat": sensors(0.030),  # Recorded for three-sensor configs only.
  }


def _intrinsics(grid: contact_lib.SensorGrid) -> np.ndarray:
  rows, cols = grid.shape
  focal = cols / (2 * np.tan(np.radians(43.0)))
  return np.array([[focal, 0, (cols - 1) / 2], [0, focal, (rows - 1) / 2], [0, 0, 1]],
                  np.float32)


def _capture_contact(tool, pose, finger, rng, config, tilt_deg) -> contact_lib.Contact:
  jitter_mm, jitter_deg = config.capture_pose_jitter_mm, config.capture_pose_jitter_deg
  return contact_lib.Contact(
      tool=tool,
      y_mm=pose["y_mm"] + rng.normal(0, jitter_mm),
      z_mm=pose["z_mm"] + rng.normal(0, jitter_mm),
      theta_deg=pose["theta_deg"] + rng.normal(0, jitter_deg),
      finger=finger,
      tilt_deg=max(rng.normal(*tilt_deg), 0.0))


def grasp_metadata(config: SimConfig, grasp_index: int) -> dict[str, np.ndarray]:
  """Everything a grasp's files store besides the images: raw labels and frames."""
  pose = commanded_pose(config, grasp_index)
  frames = _frames(pose)
  meta = {k: np.float32(v) for k, v in pose_lib.raw_from_inhand_pose(**pose).items()}
  meta.update({k: v.astype(np.float32) for k, v in frames.items()})
  return meta


@functools.lru_cache(maxsize=64)
def _session_references(config: SimConfig, tool_index: int, finger: int):
  """Each tool was recorded in one session per sensor, with one unpressed
  reference capture per finger at its start (read-only, shared)."""
  rng = np.random.default_rng([config.seed, tool_index, finger, 2])
  depth_ref = bubble_lib.reference_depth(rng, config.bubble)
  frame_ref = np.ascontiguousarray(gelslim_lib.reference(finger, rng, config.gelslim))
  for array in (depth_ref, frame_ref):
    array.setflags(write=False)
  return depth_ref, frame_ref


@functools.lru_cache(maxsize=64)
def _digit_session_reference(config: SimConfig, tool_index: int, finger: int) -> np.ndarray:
  """The DIGIT's unpressed reference of a session, from its own random stream
  (read-only, shared)."""
  rng = np.random.default_rng([config.seed, tool_index, finger, 3])
  frame_ref = digit_lib.reference(finger, rng, config.digit)
  frame_ref.setflags(write=False)
  return frame_ref


def render_finger(config: SimConfig, tool_name: str, grasp_index: int, finger: int
                  ) -> dict[str, np.ndarray]:
  """Renders every sensor's capture of one finger of one grasp.

  Deterministic in (config.seed, tool, grasp_index, finger), independent of
  call order and of whether the other finger is rendered.
  Returns imprint and depth_ref (H, W) float32 metres; frame and frame_ref
  (H, W, 3) uint8 RGB as the GelSlim records them (rotated 180 degrees).
  With `config.digit` set, also digit and digit_ref: (H, W, 3) uint8 RGB as
  the DIGIT records them (digit.DIGIT_ROTATE_K quarter turns from the Bubble).
  The references are the session's (shared, read-only arrays).
  """
  tool = dataclasses.replace(tools_lib.get_tool(tool_name), relief_scale=config.relief_scale)
  tool_index = tools_lib.tool_index(tool_name)
  pose = commanded_pose(config, grasp_index)
  out = {}
  out["depth_ref"], out["frame_ref"] = _session_references(config, tool_index, finger)
  # The sensors were recorded in separate grasps: independent pose error and squeeze.
  rng = np.random.default_rng([config.seed, tool_index, grasp_index, finger, 0])
  c = _capture_contact(tool, pose, finger, rng, config, config.bubble_tilt_deg)
  press = config.bubble_press_mm * (1 + config.bubble_press_jitter * rng.standard_normal())
  out["imprint"] = bubble_lib.render(c, press, rng, config.bubble)
  rng = np.random.default_rng([config.seed, tool_index, grasp_index, finger, 1])
  c = _capture_contact(tool, pose, finger, rng, config, config.gelslim_tilt_deg)
  press = config.gelslim_press_mm * (1 + config.gelslim_press_jitter * rng.standard_normal())
  out["frame"] = gelslim_lib.render(c, max(press, 0.05), rng, config.gelslim)
  if config.digit is not None:
    out["digit_ref"] = _digit_session_reference(config, tool_index, finger)
    rng = np.random.default_rng([config.seed, tool_index, grasp_index, finger, 2])
    c = _capture_contact(tool, pose, finger, rng, config, config.digit_tilt_deg)
    press = config.digit_press_mm * (1 + config.digit_press_jitter * rng.standard_normal())
    out["digit"] = digit_lib.render(c, max(press, 0.05), rng, config.digit)
  return out


def simulate_grasp(config: SimConfig, tool_name: str, grasp_index: int
                   ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
  """Renders one grasp; returns (bubble_record, gelslim_record) as in the .pt files."""
  meta = grasp_metadata(config, grasp_index)
  bubble_grid, gelslim_grid = config.bubble.grid, config.gelslim.grid
  imprints = np.empty((2, 1) + bubble_grid.shape, np.float32)
  depth_refs = np.empty_like(imprints)
  frames_rgb = np.empty((2, 3) + gelslim_grid.shape, np.uint8)
  refs_rgb = np.empty_like(frames_rgb)
  for finger in range(len(contact_lib.FINGERS)):
    capture = render_finger(config, tool_name, grasp_index, finger)
    imprints[finger, 0], depth_refs[finger, 0] = capture["imprint"], capture["depth_ref"]
    frames_rgb[finger] = np.moveaxis(capture["frame"], -1, 0)
    refs_rgb[finger] = np.moveaxis(capture["frame_ref"], -1, 0)
  common = {k: meta[k] for k in ("finger_tr_quat", "tool_tr_quat", "grasp_frame_quat",
                                 "theta", "x", "y")}
  bubble_record = {
      "bubble_imprint": imprints,
      "bubble_depth_ref": depth_refs,
      "K": np.stack([_intrinsics(bubble_grid)] * 2),
      "bubbles_tr_quat": meta["bubbles_tr_quat"],
      **common,
  }
  gelslim_record = {
      "gelslim": frames_rgb,
      "gelslim_ref": refs_rgb,
      "gelslim_tr_quat": meta["gelslim_tr_quat"],
      **common,
  }
  return bubble_record, gelslim_record
