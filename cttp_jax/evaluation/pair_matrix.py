"""K x K matrices of per sensor-pair results, with a Markdown and a heat-map writer.

Row = the training (or query) sensor, column = the test (or gallery) sensor.
A matrix is a JSON-able dict

    {'name', 'label', 'rows', 'cols', 'value': [[float | None]],
     'ci95': [[[low, high] | None]] or None, 'scale', 'higher_is_better'}

with None where a cell does not apply (retrieval and alignment of a sensor
with itself). `scale` multiplies stored values for display (100: fractions
shown as percent). Inputs are the per-pair results of
pairwise_classification / pairwise_pose ({(src, dst): ...}, evaluators/linear_probe.py,
pose.py), retrieval_directions ({'B->G': ...}, retrieval.py) and pair_alignment (per
unordered pair {(a, b): ...}, alignment.py).
"""

from __future__ import annotations

import itertools
from typing import Any, Callable, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
import numpy as np

from cttp_jax.rundir import io_util
from data_prep import pose as pose_lib
from data_prep import sensors as sensors_lib

Matrix = dict[str, Any]
# Per unordered pair: pair_alignment figure -> (matrix name, label, higher is better).
ALIGNMENT_METRICS = {
    "alignment": ("alignment", "alignment ||z_a - z_b||^2 (z)", False),
    "modality_gap": ("modality_gap", "modality gap (z)", False),
    "sensor_mixing": ("sensor_mixing", "sensor mixing, normalised (z)", True),
}


def unordered_pairs(sensors: Sequence[str]) -> list[tuple[str, str]]:
  """(a, b) for a before b in `sensors`: the pairs symmetric metrics are computed on."""
  return list(itertools.combinations(sensors, 2))


def matrix(cells: Mapping[tuple[str, str], Any], rows: Sequence[str], cols: Sequence[str], *,
           name: str, label: str, value: Callable[[Any], float],
           interval: Callable[[Any], Sequence[float]] | None = None, scale: float = 1.0,
           higher_is_better: bool = True) -> Matrix:
  """A matrix of `value(cells[row, col])` (and `interval(...)`); None where no cell."""
  def grid(read):
    return [[None if (r, c) not in cells else read(cells[r, c]) for c in cols] for r in rows]
  return {"name": name, "label": label, "rows": list(rows), "cols": list(cols),
          "value": grid(lambda cell: float(value(cell))),
          "ci95": None if interval is None else grid(lambda cell: [float(v) for v in interval(cell)]),
          "scale": float(scale), "higher_is_better": bool(higher_is_better)}


def _sensors(pairs: Mapping[tuple[str, str], Any]) -> tuple[list[str], list[str]]:
  """(training sensors, test sensors) in their first-seen order."""
  rows = list(dict.fromkeys(src for src, _ in pairs))
  return rows, list(dict.fromkeys(dst for _, dst in pairs))


def classification_matrix(pairs: Mapping[tuple[str, str], Mapping]) -> Matrix:
  """Tool accuracy [row: training sensor, column: test sensor], with its 95% interval."""
  rows, cols = _sensors(pairs)
  return matrix(pairs, rows, cols, name="accuracy", label="tool accuracy (%)",
                value=lambda c: c["accuracy"], interval=lambda c: c["ci95"], scale=100.0)


def pose_matrices(pairs: Mapping[tuple[str, str], Mapping]) -> dict[str, Matrix]:
  """{pose field: mean absolute error matrix with its 95% interval} (mm or degrees)."""
  rows, cols = _sensors(pairs)
  return {axis: matrix(pairs, rows, cols, name=f"pose_mae_{axis}",
                       label=f"pose |error| {axis.rsplit('_', 1)[0]} "
                             f"({axis.rsplit('_', 1)[1]})",
                       value=lambda c, a=axis: c["abs_error"][a]["mean"],
                       interval=lambda c, a=axis: c["abs_error"][a]["ci95"],
                       higher_is_better=False)
          for axis in pose_lib.POSE_FIELDS}


def retrieval_matrix(result: Mapping[str, Any], sensors: Sequence[str],
                     metric: str = "R@1") -> Matrix:
  """Retrieval `metric` [row: query sensor, column: gallery sensor]; diagonal None.

  result: retrieval.retrieval_directions of the sensors (its direction a->b is a
  querying b's gallery); a direction it lacks is None too.
  """
  cells = {(a, b): result[sensors_lib.direction(a, b)][metric] for a in sensors for b in sensors
           if a != b and sensors_lib.direction(a, b) in result}
  return matrix(cells, sensors, sensors, name=metric, label=f"retrieval {metric} (%)",
                value=lambda v: v, scale=100.0)


def alignment_matrices(results: Mapping[tuple[str, str], Mapping],
                       sensors: Sequence[str]) -> dict[str, Matrix]:
  """{metric: symmetric matrix} of pair_alignment per unordered pair; diagonal None."""
  out = {}
  for metric, (name, label, higher) in ALIGNMENT_METRICS.items():
    cells = {}
    for (a, b), result in results.items():
      found = result[metric]
      cells[a, b] = cells[b, a] = found["normalised"] if isinstance(found, Mapping) else found
    out[name] = matrix(cells, sensors, sensors, name=name, label=label, value=lambda v: v,
                       higher_is_better=higher)
  return out


# ---- Writers ----

def _cell_text(m: Matrix, i: int, j: int, digits: int) -> str:
  value = m["value"][i][j]
  if value is None:
    return "n/a"
  text = f"{m['scale'] * value:.{digits}f}"
  ci = None if m["ci95"] is None else m["ci95"][i][j]
  if ci is not None:
    text += f" [{m['scale'] * ci[0]:.{digits}f}, {m['scale'] * ci[1]:.{digits}f}]"
  return text


def _digits(m: Matrix) -> int:
  """Decimals shown: percent 1, pose errors (mm, degrees) 2, unitless figures 3."""
  return 1 if m["scale"] != 1.0 else 2 if m["name"].startswith("pose") else 3


def markdown_table(m: Matrix, corner: str = "train \\ test") -> str:
  """One matrix as a Markdown table: a row per row sensor, cells `value [low, high]`."""
  digits = _digits(m)
  head = [corner] + [sensors_lib.title(c) for c in m["cols"]]
  lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
  for i, row in enumerate(m["rows"]):
    cells = [_cell_text(m, i, j, digits) for j in range(len(m["cols"]))]
    lines.append("| " + " | ".join([f"**{sensors_lib.title(row)}**"] + cells) + " |")
  return "\n".join(lines)


def markdown_report(sections: Sequence[tuple[Matrix, str]], title: str) -> str:
  """A title, then per (matrix, corner label) its label and table."""
  parts = [f"# {title}", "",
           "Rows: the sensor the head was trained on (or the query sensor); columns: the "
           "sensor it is tested on (or the gallery). Cells: value [95% grasp-bootstrap "
           "interval] where there is one; n/a where the pair does not apply.", ""]
  for m, corner in sections:
    parts += [f"## {m['label']}", "", markdown_table(m, corner), ""]
  return "\n".join(parts)


def write_markdown(path: str, sections: Sequence[tuple[Matrix, str]], title: str) -> str:
  with open(path, "w") as f:
    f.write(markdown_report(sections, title))
  return path


def heatmaps(matrices: Sequence[Matrix], path: str, title: str, *,
             axis_labels: Sequence[tuple[str, str]] | None = None) -> str:
  """PNG with one annotated heat map per matrix; `axis_labels[i]` = (y label, x label).

  Colours run light (worse) to dark (better): viridis, reversed where higher
  is better, over 0-100 for percentages and the panel's range otherwise; n/a
  cells are grey. Returns `path`.
  """
  cols = min(4, len(matrices))
  rows = -(-len(matrices) // cols)
  k = max(len(m["cols"]) for m in matrices)
  size = 1.0 + 1.05 * k
  fig, axes = plt.subplots(rows, cols, figsize=(size * cols + 0.8, size * rows + 0.6),
                           squeeze=False)
  for n, (ax, m) in enumerate(zip(axes.flat, matrices)):
    values = np.array([[np.nan if v is None else m["scale"] * v for v in r] for r in m["value"]],
                      np.float64)
    cmap = plt.get_cmap("viridis_r" if m["higher_is_better"] else "viridis").with_extremes(
        bad="#d9d9d9")
    finite = values[np.isfinite(values)]
    low, high = (finite.min(), finite.max()) if finite.size else (0.0, 1.0)
    if m["scale"] == 100.0:
      low, high = 0.0, 100.0  # Percentages on one scale, so panels and runs compare.
    if high - low < 1e-12:
      low, high = low - 0.5, high + 0.5  # One value: a mid colour, not a divide by zero.
    ax.imshow(np.ma.masked_invalid(values), cmap=cmap, vmin=low, vmax=high)
    digits = _digits(m)
    for i in range(values.shape[0]):
      for j in range(values.shape[1]):
        text = _cell_text(m, i, j, digits).replace(" [", "\n[")
        shade = 0.5 if not np.isfinite(values[i, j]) else (values[i, j] - low) / (high - low)
        dark = shade > 0.55 if m["higher_is_better"] else shade < 0.45
        ax.text(j, i, text, ha="center", va="center", fontsize=7,
                color="white" if dark else "black")
    ax.set_xticks(range(len(m["cols"])), [sensors_lib.title(s) for s in m["cols"]], fontsize=7)
    ax.set_yticks(range(len(m["rows"])), [sensors_lib.title(s) for s in m["rows"]], fontsize=7)
    y_label, x_label = axis_labels[n] if axis_labels else ("train", "test")
    ax.set_ylabel(y_label, fontsize=8)
    ax.set_xlabel(x_label, fontsize=8)
    ax.set_title(m["label"], fontsize=8)
  for ax in list(axes.flat)[len(matrices):]:
    ax.axis("off")
  fig.suptitle(title, fontsize=10)
  fig.tight_layout()
  return io_util.save_figure(fig, path, dpi=120, tight=False)
