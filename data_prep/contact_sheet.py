"""Contact sheets: the sensors side by side for several tools and poses.

A config with a DIGIT (`SimConfig.digit`, presets `*3`) adds its frame and diff.
"""

from __future__ import annotations

import os
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
from matplotlib import patches  # pylint: disable=g-import-not-at-top
import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
import numpy as np  # pylint: disable=g-import-not-at-top

from data_prep.simulator import simulate


def _panels(bubble_record, gelslim_record, finger: int):
  imprint_mm = bubble_record["bubble_imprint"][finger, 0] * 1e3
  frame = np.moveaxis(gelslim_record["gelslim"][finger], 0, -1)
  ref = np.moveaxis(gelslim_record["gelslim_ref"][finger], 0, -1)
  diff = (frame.astype(np.float32) - ref) / 255.0
  return imprint_mm, frame, diff


def _view_in_bubble(config: simulate.SimConfig, finger: int, extent_mm: tuple[float, float],
                    colour: str = "white") -> patches.Rectangle:
  """A field of view (height, width in mm in the Bubble's frame, centred on the
  grasp) as a rectangle in Bubble pixel coordinates."""
  grid, pitch = config.bubble.grid, config.bubble.grid.pitch_mm
  rows, cols = grid.shape
  cu, cv = config.bubble.centre_mm[finger]  # The Bubble's centre from the grasp centre.
  height, width = extent_mm
  x0 = (cols - 1) / 2 + (-cu - width / 2) / pitch
  y0 = (rows - 1) / 2 + (-cv - height / 2) / pitch
  return patches.Rectangle((x0, y0), width / pitch, height / pitch, fill=False,
                           edgecolor=colour, linestyle="--", linewidth=0.6)


def _gelslim_view_in_bubble(config: simulate.SimConfig, finger: int) -> patches.Rectangle:
  """The GelSlim's field of view as a rectangle in Bubble pixel coordinates."""
  return _view_in_bubble(config, finger, config.gelslim.grid.extent_mm)


def _digit_panels(config: simulate.SimConfig, tool: str, grasp: int, finger: int):
  capture = simulate.render_finger(config, tool, grasp, finger)
  frame, ref = capture["digit"], capture["digit_ref"]
  return frame, (frame.astype(np.float32) - ref) / 255.0


def write_contact_sheet(path: str, config: simulate.SimConfig, tool_names: Sequence[str],
                        grasp_indices: Sequence[int], finger: int = 0,
                        diff_gain: float = 3.0) -> str:
  """Writes a PNG: one row per tool; per grasp, Bubble | GelSlim | GelSlim diff,
  then DIGIT | DIGIT diff when `config.digit` is set. (Long: the figure's layout,
  panel by panel, in reading order.)

  The GelSlim and DIGIT panels are shown as the sensors record them (rotated
  180 degrees and a clockwise quarter turn relative to the Bubble); the dashed
  boxes on the Bubble panel are their views (white: GelSlim, orange: DIGIT).
  The diff is shown as 0.5 + gain * diff.
  """
  if not tool_names or not grasp_indices:
    raise ValueError("write_contact_sheet needs at least one tool and one grasp")
  has_digit = config.digit is not None
  per_grasp = 5 if has_digit else 3
  cols = per_grasp * len(grasp_indices)
  fig, axes = plt.subplots(len(tool_names), cols, figsize=(1.9 * cols, 1.45 * len(tool_names) + 0.8),
                           squeeze=False, layout="constrained")
  for row, tool in enumerate(tool_names):
    for k, grasp in enumerate(grasp_indices):
      bubble, gelslim = simulate.simulate_grasp(config, tool, grasp)
      imprint_mm, frame, diff = _panels(bubble, gelslim, finger)
      pose = simulate.commanded_pose(config, grasp)
      grasp_axes = axes[row, per_grasp * k:per_grasp * (k + 1)]
      ax_b, ax_g, ax_d = grasp_axes[:3]
      image = ax_b.imshow(imprint_mm, cmap="viridis", vmin=-2, vmax=20)
      ax_b.add_patch(_gelslim_view_in_bubble(config, finger))
      ax_g.imshow(frame)
      ax_d.imshow(np.clip(0.5 + diff_gain * diff, 0, 1))
      if has_digit:
        ax_b.add_patch(_view_in_bubble(config, finger, config.digit.view_grid.extent_mm,
                                       colour="orange"))
        digit_frame, digit_diff = _digit_panels(config, tool, grasp, finger)
        grasp_axes[3].imshow(digit_frame)
        grasp_axes[4].imshow(np.clip(0.5 + diff_gain * digit_diff, 0, 1))
      if row == 0:
        ax_b.set_title(f"Bubble imprint\ny={pose['y_mm']:.1f} z={pose['z_mm']:.1f} "
                       f"th={pose['theta_deg']:.0f}", fontsize=7)
        ax_g.set_title("GelSlim frame", fontsize=7)
        ax_d.set_title(f"GelSlim diff x{diff_gain:g}", fontsize=7)
        if has_digit:
          grasp_axes[3].set_title("DIGIT frame", fontsize=7)
          grasp_axes[4].set_title(f"DIGIT diff x{diff_gain:g}", fontsize=7)
      if k == 0:
        ax_b.set_ylabel(tool.replace("pattern_", "").replace("_", " "), fontsize=7)
      for ax in grasp_axes:
        ax.set_xticks([])
        ax.set_yticks([])
  fig.colorbar(image, ax=axes[-1, :].tolist(), location="bottom", shrink=0.3, aspect=40,
               label="Bubble imprint (mm)")
  title = (f"Simulated paired touches ({'right' if finger == 0 else 'left'} finger). The "
           "GelSlim sees the dashed box of the Bubble's view (the authors' alignment) and is "
           "mounted rotated 180 degrees.")
  if has_digit:
    title += ("\nThe DIGIT sees the orange box and is mounted in portrait: its frame turned a "
              "quarter turn counter-clockwise is in the Bubble's orientation.")
  fig.suptitle(title, fontsize=8)
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  fig.savefig(path, dpi=80, bbox_inches="tight")
  plt.close(fig)
  return path
