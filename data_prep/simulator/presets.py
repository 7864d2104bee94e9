"""Named simulator settings, one per dataset config.

  full: the real sizes (12 tools x 1344 grasps x 2 fingers, full resolution).
  demo: CPU-friendly (12 x 84 grasps, half-resolution Bubble, GelSlim at 3/8).
  large: the demo's resolution with 4x its grasps (12 x 336): the scaling
    study's and the reference sweep's data (docs/reports/scaling/report.md).
  tiny: for tests (12 x 42 grasps, small images).
  full3, demo3, large3, tiny3: the same plus a third sensor, a simulated DIGIT
    (digit.py) at the same relative resolution: 320x240 (full), 120x90 (demo,
    large: 3/8), 48x36 (tiny). Their Bubble and GelSlim images are those of
    the two-sensor preset, bit for bit.
Lower resolutions keep the same physical fields of view (larger pixels).

Sensitivity axes (the identity study's data side, docs/reports/identity/report.md): each
is `large` with one thing changed, never the default simulator, which stays
matched to the real frames (docs/simulator.md).
  xlarge: the real data's number of grasps (12 x 1344, 4x large) at large's
    resolution, so that only the data scale changes.
  large_relief0.5, large_relief2: ridges half / twice as tall and grooves half /
    twice as deep (3 mm and 1.5 mm printed): how visible the tool's pattern is.
  large_pose0.5: grasp poses half as spread (theta within 15 degrees instead of
    30, y and z within 2.5 mm instead of 5): how diverse the poses are.
  tiny_relief2: the tiny preset with twice the relief (tests).

More tools for pretraining (the one-encoder issue's tool-diversity lever):
  xlarge_tools, tiny_tools: xlarge / tiny, the same twelve tools' images and splits
    bit for bit, plus a split `extra_tools_train` of nine more tools
    (tools.EXTRA_TOOLS), every grasp of each, that only pretraining reads (a
    config's data.train_split "train+extra_tools_train"); the probes never see them.
"""

from __future__ import annotations

import dataclasses

from data_prep.simulator import bubble as bubble_lib
from data_prep.simulator import contact as contact_lib
from data_prep.simulator import digit as digit_lib
from data_prep.simulator import gelslim as gelslim_lib
from data_prep.simulator import simulate
from data_prep.simulator import tools as tools_lib

_FULL_BUBBLE = bubble_lib.BubbleParams().grid
_FULL_GELSLIM = gelslim_lib.GelSlimParams().grid
_FULL_DIGIT = digit_lib.DigitParams().grid


def _scaled(grid: contact_lib.SensorGrid, rows: int, cols: int) -> contact_lib.SensorGrid:
  return contact_lib.SensorGrid((rows, cols), grid.pitch_mm * grid.shape[0] / rows)


def _preset(num_positions: int, bubble_shape, gelslim_shape, seed: int = 0) -> simulate.SimConfig:
  return simulate.SimConfig(
      num_positions=num_positions,
      bubble=dataclasses.replace(bubble_lib.BubbleParams(), grid=_scaled(_FULL_BUBBLE, *bubble_shape)),
      gelslim=dataclasses.replace(gelslim_lib.GelSlimParams(),
                                  grid=_scaled(_FULL_GELSLIM, *gelslim_shape)),
      seed=seed)


def _with_digit(config: simulate.SimConfig, digit_shape) -> simulate.SimConfig:
  digit = dataclasses.replace(digit_lib.DigitParams(), grid=_scaled(_FULL_DIGIT, *digit_shape))
  return dataclasses.replace(config, digit=digit)


_TWO_SENSORS = {
    "full": simulate.SimConfig(num_positions=64),
    "demo": _preset(4, (70, 88), (120, 160)),
    "large": _preset(16, (70, 88), (120, 160)),
    "tiny": _preset(2, (35, 44), (60, 80)),
}
_DIGIT_SHAPES = {"full": (320, 240), "demo": (120, 90), "large": (120, 90), "tiny": (48, 36)}

_LARGE = _TWO_SENSORS["large"]
_SENSITIVITY = {
    "xlarge": dataclasses.replace(_LARGE, num_positions=64),
    "large_relief0.5": dataclasses.replace(_LARGE, relief_scale=0.5),
    "large_relief2": dataclasses.replace(_LARGE, relief_scale=2.0),
    "large_pose0.5": dataclasses.replace(_LARGE, theta_range_deg=15.0, y_range_mm=2.5,
                                         z_range_mm=2.5),
    "tiny_relief2": dataclasses.replace(_TWO_SENSORS["tiny"], relief_scale=2.0),
}

# Presets with the extra tools, each rendering exactly as the preset it names.
WITH_EXTRA_TOOLS = {"xlarge_tools": "xlarge", "tiny_tools": "tiny"}
EXTRA_TOOLS_SPLIT = "extra_tools_train"

PRESETS = {
    **_TWO_SENSORS,
    **{f"{name}3": _with_digit(config, _DIGIT_SHAPES[name])
       for name, config in _TWO_SENSORS.items()},
    **_SENSITIVITY,
}
PRESETS.update({name: PRESETS[base] for name, base in WITH_EXTRA_TOOLS.items()})


def get_preset(name: str) -> simulate.SimConfig:
  if name not in PRESETS:
    raise ValueError(f"Unknown simulator config {name!r}; choose one of {', '.join(PRESETS)}")
  return PRESETS[name]


def extra_tools(name: str) -> tuple[str, ...]:
  """The pretraining-only tools of preset `name` (none for most)."""
  get_preset(name)
  return tools_lib.EXTRA_TOOL_NAMES if name in WITH_EXTRA_TOOLS else ()
