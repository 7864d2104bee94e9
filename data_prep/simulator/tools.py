"""The simulated tool set: 3D-printed handles whose grasped faces carry patterns.

Each tool is a handle of rectangular cross-section (or a round rod) whose two
grasped side faces carry the same relief pattern. The names and the
seen/unseen split follow the real Touch2Touch tools (docs/paper_settings.md §1),
so that split logic and reports are identical for both sources. Several tools
share a family (2 lines at three angles; 3 lines at two angles) so that
telling them apart needs the pattern's orientation relative to the handle's
edge, not just the presence of lines.

The fingers hold the handle near one of its long edges, as in the real frames
(data_prep/validation/sim_vs_real.py, docs/simulator.md): the edge runs along the handle
axis just beside the grasp centre, and the face extends past both sensors'
views on the other side. The pattern sits on the face a few mm inside the edge.

Face coordinates (s, t) are in mm: s across the face, t along the handle
axis, origin at the grasp centre. The face covers EDGE_S < s < EDGE_S +
FACE_WIDTH; the tip (t = TIP_T) lies beyond the sensors' fields of view.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from data_prep import touch2touch_layout as layout

EDGE_S = -3.0  # mm: the face's grasped long edge, just left of the grasp centre.
FACE_WIDTH = 80.0  # mm across the face; its far edge lies outside the views.
TIP_T = 60.0  # mm from the grasp centre to the handle's tip (out of view).
EDGE_ROUND = 4.0  # mm, rounding radius of the face's edges.
PATTERN_S = 3.0  # mm: the pattern's centre, this far right of the grasp centre.
RIDGE_HEIGHT = 3.0  # mm that a ridge stands proud of the face.
RIDGE_HALF_WIDTH = 1.5  # mm.
GROOVE_DEPTH = 1.5  # mm that a groove is cut into the face.
ROD_RADIUS = 8.0  # mm, for the round rod.


@dataclasses.dataclass(frozen=True)
class Tool:
  name: str
  # "lines", "rod", "curve", "cross", "dots", "ring", "chevron"; "polyline" (EXTRA_TOOLS).
  family: str
  kind: str = "ridge"  # "ridge" (protrudes) or "groove" (cut in).
  num_lines: int = 0
  angle_deg: float = 0.0  # Line angle relative to the peg axis.
  spacing: float = 8.0  # mm between neighbouring lines.
  # Ridge height and groove depth times this: 1 for the printed tools; other
  # values only in the simulator's sensitivity presets (presets.py, *_relief*).
  relief_scale: float = 1.0
  # "polyline": the ridge's centre-line through these (s, t) points (mm), in order.
  points: tuple[tuple[float, float], ...] = ()


TOOLS: tuple[Tool, ...] = (
    Tool("pattern_01_2_lines_angle_1", "lines", "ridge", 2, 0.0, 9.0),
    Tool("pattern_02_2_lines_angle_2", "lines", "ridge", 2, 45.0, 9.0),
    Tool("pattern_03_2_lines_angle_3", "lines", "ridge", 2, 90.0, 9.0),
    Tool("pattern_04_3_lines_angle_1", "lines", "groove", 3, 0.0, 7.0),
    Tool("pattern_05_3_lines_angle_2", "lines", "groove", 3, 45.0, 7.0),
    Tool("pattern_06_5_lines_angle_1", "lines", "ridge", 5, 0.0, 5.5),
    Tool("pattern_31_rod", "rod"),
    Tool("pattern_32", "curve"),
    Tool("pattern_33", "cross"),
    Tool("pattern_35", "dots"),
    Tool("pattern_36", "ring"),
    Tool("pattern_37", "chevron"),
)
TOOL_NAMES: tuple[str, ...] = tuple(t.name for t in TOOLS)
if TOOL_NAMES != layout.KNOWN_TOOLS:  # One modelled tool per real one, in its order.
  raise AssertionError(f"simulated tools {TOOL_NAMES} differ from the real {layout.KNOWN_TOOLS}")
UNSEEN_TOOLS: tuple[str, ...] = layout.UNSEEN_TOOLS
SEEN_TOOLS: tuple[str, ...] = tuple(
    n for n in TOOL_NAMES if n not in UNSEEN_TOOLS)

# Pretraining-only tools (the `*_tools` presets' extra_tools_train split): more patterns
# for pretraining to see, printed like the others (same relief, face and grasp; physics
# unchanged). None has a real counterpart, and none is a variant of an unseen tool's family
# (3 grooves, dots, ring), so that no unseen tool has a near twin among them: ridges in 2
# lines at new angles and in 4 lines, and ridges along polylines of new shapes.
EXTRA_TOOLS: tuple[Tool, ...] = (
    Tool("extra_01_2_lines_angle_30", "lines", "ridge", 2, 30.0, 9.0),
    Tool("extra_02_2_lines_angle_60", "lines", "ridge", 2, 60.0, 9.0),
    Tool("extra_03_4_lines_angle_1", "lines", "ridge", 4, 0.0, 6.5),
    Tool("extra_04_4_lines_angle_3", "lines", "ridge", 4, 90.0, 6.5),
    Tool("extra_05_zigzag", "polyline",
         points=((0.0, -15.0), (4.0, -9.0), (-4.0, -3.0), (4.0, 3.0), (-4.0, 9.0), (0.0, 15.0))),
    Tool("extra_06_square", "polyline",
         points=((-5.0, -5.0), (5.0, -5.0), (5.0, 5.0), (-5.0, 5.0), (-5.0, -5.0))),
    Tool("extra_07_triangle", "polyline",
         points=((-6.0, -5.0), (6.0, -5.0), (0.0, 6.0), (-6.0, -5.0))),
    Tool("extra_08_t_bar", "polyline",
         points=((-7.0, 5.0), (7.0, 5.0), (0.0, 5.0), (0.0, -9.0))),
    Tool("extra_09_x_cross", "polyline",
         points=((-7.0, -7.0), (7.0, 7.0), (0.0, 0.0), (-7.0, 7.0), (7.0, -7.0))),
)
EXTRA_TOOL_NAMES: tuple[str, ...] = tuple(t.name for t in EXTRA_TOOLS)


def get_tool(name: str) -> Tool:
  for tool in TOOLS + EXTRA_TOOLS:
    if tool.name == name:
      return tool
  raise ValueError(f"Unknown tool {name!r}; known tools: {', '.join(TOOL_NAMES + EXTRA_TOOL_NAMES)}")


def tool_index(name: str) -> int:
  """The tool's place among TOOLS then EXTRA_TOOLS: its render seed and its label (a
  dataset with extra tools lists them after the twelve, so theirs keep their labels)."""
  names = TOOL_NAMES + EXTRA_TOOL_NAMES
  if name not in names:
    get_tool(name)  # Raises, naming the known tools.
  return names.index(name)


def _ridge_profile(dist: np.ndarray, half_width: float, height: float) -> np.ndarray:
  """Rounded (half-cylinder) cross-section of a printed ridge."""
  u = np.clip(dist / half_width, 0.0, 1.0)
  return height * np.sqrt(1.0 - u * u)


def _nearest_line_distance(q: np.ndarray, num_lines: int, spacing: float) -> np.ndarray:
  """Distance from coordinate q to the nearest of `num_lines` centred lines."""
  centre = (num_lines - 1) / 2.0
  index = np.clip(np.rint(q / spacing + centre), 0, num_lines - 1)
  return np.abs(q - (index - centre) * spacing)


def _polyline_distance(s: np.ndarray, t: np.ndarray,
                       points: tuple[tuple[float, float], ...]) -> np.ndarray:
  """Distance from each point to the nearest segment of the polyline through `points`."""
  best = np.full(np.broadcast(s, t).shape, np.inf, np.float32)
  for (s0, t0), (s1, t1) in zip(points[:-1], points[1:]):
    ds, dt = s1 - s0, t1 - t0
    # A repeated point (a segment of length 0) is its own nearest point: u = 0.
    u = np.clip(((s - s0) * ds + (t - t0) * dt) / max(ds * ds + dt * dt, 1e-12), 0.0, 1.0)
    best = np.minimum(best, np.hypot(s - s0 - u * ds, t - t0 - u * dt))
  return best


def _pattern_distance(tool: Tool, s: np.ndarray, t: np.ndarray) -> np.ndarray:
  """Distance (mm) from each face point to the tool's pattern centre-lines."""
  if tool.family == "lines":
    a = np.radians(tool.angle_deg)
    q = s * np.cos(a) - t * np.sin(a)  # Coordinate across the lines.
    return _nearest_line_distance(q, tool.num_lines, tool.spacing)
  if tool.family == "curve":
    amplitude, wavelength = 3.0, 16.0
    phase = 2 * np.pi * t / wavelength
    q = s - amplitude * np.sin(phase)
    slope = amplitude * 2 * np.pi / wavelength * np.cos(phase)
    return np.abs(q) / np.sqrt(1.0 + slope * slope)
  if tool.family == "cross":
    return np.minimum(np.abs(s - 2.5), np.abs(t + 2.0))
  if tool.family == "dots":
    pitch = 5.0
    ds = s - pitch * np.clip(np.rint(s / pitch), -2, 2)
    dt = t - pitch * np.clip(np.rint(t / pitch), -2, 2)
    return np.sqrt(ds * ds + dt * dt)
  if tool.family == "ring":
    return np.abs(np.sqrt(s * s + (t - 1.0) ** 2) - 6.0)
  if tool.family == "chevron":
    b = np.radians(35.0)
    return np.abs(t - 3.0 - np.abs(s) * np.tan(b)) * np.cos(b)
  if tool.family == "polyline":
    if len(tool.points) < 2:
      raise ValueError(f"Tool {tool.name!r}: a polyline needs 2 or more points, got {tool.points}")
    return _polyline_distance(s, t, tool.points)
  raise ValueError(f"Tool {tool.name!r} has an unknown family {tool.family!r}")


def face_relief(tool: Tool, s: np.ndarray, t: np.ndarray,
                tilt_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
  """Height of the grasped face (mm, towards the sensor) and its footprint.

  Returns (height, inside): `height` is relative to the flat face at its
  grasped edge (ridges > 0, grooves < 0, the rod's flanks < 0) and is only
  meaningful where `inside`. Held near its edge, a handle pivots on it:
  `tilt_deg` turns the face away from the sensor about the edge (the rod,
  having no edge, does not tilt).
  """
  s = np.asarray(s, np.float32)
  t = np.asarray(t, np.float32)
  if tool.family == "rod":
    inside = (np.abs(s) < ROD_RADIUS) & (t < TIP_T)
    ss = np.clip(np.abs(s) / ROD_RADIUS, 0.0, 1.0)
    height = ROD_RADIUS * (np.sqrt(1.0 - ss * ss) - 1.0)
  else:
    inside = (s > EDGE_S) & (s < EDGE_S + FACE_WIDTH) & (t < TIP_T)
    # Rounded edges: the face falls away within EDGE_ROUND of its outline.
    edge = np.minimum(np.minimum(s - EDGE_S, EDGE_S + FACE_WIDTH - s), TIP_T - t)
    e = np.clip(1.0 - edge / EDGE_ROUND, 0.0, 1.0)
    height = -EDGE_ROUND * (1.0 - np.sqrt(1.0 - e * e))
    height = height - (s - np.float32(EDGE_S)) * np.float32(np.tan(np.radians(tilt_deg)))
    dist = _pattern_distance(tool, s - np.float32(PATTERN_S), t)
    if tool.kind == "ridge":
      height = height + _ridge_profile(dist, RIDGE_HALF_WIDTH, RIDGE_HEIGHT * tool.relief_scale)
    else:
      height = height - _ridge_profile(dist, RIDGE_HALF_WIDTH, GROOVE_DEPTH * tool.relief_scale)
  return height.astype(np.float32), inside


def max_relief(tool: Tool) -> float:
  """The face's highest point above the flat face (mm): where contact starts."""
  if tool.family == "rod":
    return 0.0
  return RIDGE_HEIGHT * tool.relief_scale if tool.kind == "ridge" else 0.0
