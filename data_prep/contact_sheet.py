"""Contact sheets: both sensors side by side for several tools and poses."""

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


def _gelslim_view_in_bubble(config: simulate.SimConfig, finger: int) -> patches.Rectangle:
  """The GelSlim's field of view as a rectangle in Bubble pixel coordinates."""
  grid, pitch = config.bubble.grid, config.bubble.grid.pitch_mm
  rows, cols = grid.shape
  cu, cv = config.bubble.centre_mm[finger]  # The Bubble's centre from the grasp centre.
  height, width = config.gelslim.grid.extent_mm
  x0 = (cols - 1) / 2 + (-cu - width / 2) / pitch
  y0 = (rows - 1) / 2 + (-cv - height / 2) / pitch
  return patches.Rectangle((x0, y0), width / pitch, height / pitch, fill=False,
                           edgecolor="white", linestyle="--", linewidth=0.6)


def write_contact_sheet(path: str, config: simulate.SimConfig, tool_names: Sequence[str],
                        grasp_indices: Sequence[int], finger: int = 0,
                        diff_gain: float = 3.0) -> str:
  """Writes a PNG: one row per tool; per grasp, Bubble | GelSlim | GelSlim diff.

  The GelSlim panels are shown as the sensor records them (rotated 180 degrees
  relative to the Bubble); the dashed box on the Bubble panel is the GelSlim's
  view. The diff is shown as 0.5 + gain * diff.
  """
  if not tool_names or not grasp_indices:
    raise ValueError("write_contact_sheet needs at least one tool and one grasp")
  cols = 3 * len(grasp_indices)
  fig, axes = plt.subplots(len(tool_names), cols, figsize=(1.9 * cols, 1.45 * len(tool_names) + 0.8),
                           squeeze=False, layout="constrained")
  for row, tool in enumerate(tool_names):
    for k, grasp in enumerate(grasp_indices):
      bubble, gelslim = simulate.simulate_grasp(config, tool, grasp)
      imprint_mm, frame, diff = _panels(bubble, gelslim, finger)
      pose = simulate.commanded_pose(config, grasp)
      ax_b, ax_g, ax_d = axes[row, 3 * k:3 * k + 3]
      image = ax_b.imshow(imprint_mm, cmap="viridis", vmin=-2, vmax=20)
      ax_b.add_patch(_gelslim_view_in_bubble(config, finger))
      ax_g.imshow(frame)
      ax_d.imshow(np.clip(0.5 + diff_gain * diff, 0, 1))
      if row == 0:
        ax_b.set_title(f"Bubble imprint\ny={pose['y_mm']:.1f} z={pose['z_mm']:.1f} "
                       f"th={pose['theta_deg']:.0f}", fontsize=7)
        ax_g.set_title("GelSlim frame", fontsize=7)
        ax_d.set_title(f"GelSlim diff x{diff_gain:g}", fontsize=7)
      if k == 0:
        ax_b.set_ylabel(tool.replace("pattern_", "").replace("_", " "), fontsize=7)
      for ax in (ax_b, ax_g, ax_d):
        ax.set_xticks([])
        ax.set_yticks([])
  fig.colorbar(image, ax=axes[-1, :].tolist(), location="bottom", shrink=0.3, aspect=40,
               label="Bubble imprint (mm)")
  fig.suptitle(f"Simulated paired touches ({'right' if finger == 0 else 'left'} finger). The "
               "GelSlim sees the dashed box of the Bubble's view (the authors' alignment) and is "
               "mounted rotated 180 degrees.", fontsize=8)
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  fig.savefig(path, dpi=80, bbox_inches="tight")
  plt.close(fig)
  return path
