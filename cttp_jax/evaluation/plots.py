"""Charts of evaluation results that several reports share (grouped accuracy bars, a run's
learning curves, curve panels)."""

from __future__ import annotations

from typing import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
import numpy as np

from cttp_jax.rundir import io_util

# The paper's four groups of tool classification: (label, figure, chance figure).
ACCURACY_GROUPS = (
    ("Unseen grasps\nwithin sensor", "unseen_grasps/within", "unseen_grasps/chance"),
    ("Unseen grasps\nacross sensors", "unseen_grasps/across", "unseen_grasps/chance"),
    ("Unseen tools\nwithin sensor", "unseen_tools/within", "unseen_tools/chance"),
    ("Unseen tools\nacross sensors", "unseen_tools/across", "unseen_tools/chance"))


def grouped_accuracy_bars(series: Mapping[str, Mapping[str, tuple]], path: str, title: str) -> str:
  """Bars per series (batch size, method) in the paper's four groups, chance dotted.

  `series[label]` maps 'unseen_grasps/within' etc. (and '<setting>/chance',
  the figures of registry.summarise) to (mean, std, n) in percent; std is
  drawn when n > 1. Returns `path`.
  """
  labels = list(series)
  width = 0.8 / len(labels)
  colors = plt.cm.viridis(np.linspace(0.15, 0.85, len(labels)))
  fig, ax = plt.subplots(figsize=(10.5, 4.2))
  for g, (_, key, chance_key) in enumerate(ACCURACY_GROUPS):
    for i, label in enumerate(labels):
      mean, std, n = series[label][key]
      ax.bar(g + (i - (len(labels) - 1) / 2) * width, mean, width * 0.95, color=colors[i],
             yerr=std if n > 1 else None, capsize=2, label=label if g == 0 else None)
    chance = series[labels[0]][chance_key][0]
    ax.hlines(chance, g - 0.45, g + 0.45, colors="k", linestyles=":", linewidth=1.2,
              label="chance" if g == 0 else None)
  ax.set_xticks(range(len(ACCURACY_GROUPS)), [g[0] for g in ACCURACY_GROUPS])
  ax.set_ylabel("tool classification top-1 (%)")
  ax.set_ylim(0, 100)
  # Beside the axes: inside, a legend lands on some group's bars.
  ax.legend(fontsize=8, frameon=False, loc="upper left", bbox_to_anchor=(1.01, 1.0))
  ax.set_title(title)
  fig.tight_layout()
  return io_util.save_figure(fig, path, dpi=120, tight=False)


# The learning curves a reader looks at first, one question a panel: (panel title,
# [(line label, figure logged as <prefix><figure>)]); the first figure of a line's
# alternatives that was logged is drawn. Every other logged figure (gallery sizes,
# alignment, purity, ...) stays in RUN/metrics.jsonl only.
CURVE_PANELS = (
    ("training loss (mean over each log window)", (("loss", ("loss",)),)),
    ("kNN tool accuracy (%), unseen grasps",
     (("within", ("unseen_grasps/knn_within",)), ("across", ("unseen_grasps/knn_across",)))),
    ("kNN tool accuracy (%), unseen tools",
     (("within", ("unseen_tools/knn_within",)), ("across", ("unseen_tools/knn_across",)))),
    ("cross-sensor retrieval R@1 (%), unseen grasps",
     (("z", ("unseen_grasps/retrieval_R@1", "retrieval/z_R@1")),)),
    ("sensor mixing (z; 1 = mixed), unseen grasps", (("z", ("unseen_grasps/mixing_z",)),)),
)


def learning_curve_panels(metrics, prefix: str = "eval/") -> list[tuple[str, list[tuple[str, str]]]]:
  """The panels of `learning_curves` that `metrics` has: [(title, [(label, key)])], a
  panel kept when any of its lines was logged; the loss is logged as `loss`, every
  other figure as `<prefix><figure>`."""
  logged = {k for m in metrics for k in m}
  panels = []
  for title, lines in CURVE_PANELS:
    found = []
    for label, figures in lines:
      keys = [f if f == "loss" else prefix + f for f in figures]
      key = next((k for k in keys if k in logged), None)
      if key is not None:
        found.append((label, key))
    if found:
      panels.append((title, found))
  return panels


def learning_curves(metrics, path: str, prefix: str = "eval/", title: str = "") -> str | None:
  """The training loss and, where config.train_evals logged them, kNN tool accuracy
  within and across sensors on unseen grasps and on unseen tools, cross-sensor
  retrieval R@1 and sensor mixing, one panel each (CURVE_PANELS), against the training
  step; the other logged figures are in RUN/metrics.jsonl. None when no loss was logged."""
  if not any("loss" in m for m in metrics):
    return None
  panels = learning_curve_panels(metrics, prefix)
  fig, axes = plt.subplots(1, len(panels), figsize=(3.3 * len(panels), 2.9), squeeze=False)
  for ax, (panel, lines) in zip(axes[0], panels):
    for label, key in lines:
      points = [(m["step"], m[key]) for m in metrics if key in m]
      ax.plot(*zip(*points), "-o", markersize=2.5, label=label)
    if len(lines) > 1:
      ax.legend(fontsize=7, frameon=False)
    ax.set_title(panel, fontsize=8)
    ax.set_xlabel("step", fontsize=8)
    ax.tick_params(labelsize=7)
  curves = len(panels) > 1
  fig.suptitle(title or ("Learning curves (config.train_evals on a fixed subset; every "
                         "figure in metrics.jsonl)" if curves else
                         "Training loss (mean over each log window)"), fontsize=10)
  fig.tight_layout()
  return io_util.save_figure(fig, path, dpi=110, tight=False)


def curve_panels(panels, path: str, title: str, xlabel: str = "pairs seen (thousands)") -> str:
  """One panel per entry of `panels` ({panel title: [(label, x, y, band, plot kwargs)]}),
  side by side; `band` is None or (low, high) arrays shaded around the line."""
  fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.6), squeeze=False)
  for ax, (panel, lines) in zip(axes[0], panels.items()):
    for label, x, y, band, kwargs in lines:
      ax.plot(x, y, label=label, **kwargs)
      if band is not None:
        ax.fill_between(x, band[0], band[1], color=kwargs.get("color"), alpha=0.2)
    ax.set_title(panel, fontsize=9)
    ax.set_xlabel(xlabel, fontsize=8)
    ax.tick_params(labelsize=7)
  axes[0][0].legend(fontsize=6.5)
  fig.suptitle(title, fontsize=10)
  fig.tight_layout()
  return io_util.save_figure(fig, path, dpi=110, tight=False)
