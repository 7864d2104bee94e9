"""What every study's report shares: aggregating runs over seeds, table cells with their
intervals, and learning-curve plots."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
import numpy as np

from cttp_jax.evaluation import plots
from cttp_jax.rundir import metrics_writer
from experiments import claims


def aggregate(summaries: Mapping[int, Sequence[Mapping[str, float]]]) -> dict[int, dict[str, tuple]]:
  """{batch size: [summary per seed]} -> {batch size: {metric: (mean, std, n)}}."""
  out = {}
  for bs, runs in sorted(summaries.items()):
    out[bs] = {k: (float(np.mean([r[k] for r in runs])), float(np.std([r[k] for r in runs])),
                   len(runs)) for k in runs[0]}
  return out


CURVE_KEYS = ("unseen_grasps/knn_within", "unseen_grasps/knn_across",
              "unseen_grasps/retrieval_R@1", "unseen_grasps/mixing_z")


def plot_learning_curves(run_dirs: Mapping[Any, Sequence[str]], path: str,
                         keys: Sequence[str] = CURVE_KEYS, batch_size: int | None = None,
                         title: str = "Learning curves per batch size") -> str | None:
  """The runs' learning curves (config.train_evals, validation grasps) against pairs
  seen: per batch size (the keys of `run_dirs`; or per model, all at `batch_size`)
  the mean over seeds, shaded between the lowest and highest seed. None when no
  run logged curves."""
  curves = {}
  for key_, dirs in (sorted(run_dirs.items()) if batch_size is None else run_dirs.items()):
    bs = key_ if batch_size is None else batch_size
    per_seed = [metrics_writer.read_metrics(d) for d in dirs]
    for key in keys:
      points = [np.array([(m["step"], m[f"eval/{key}"]) for m in ms if f"eval/{key}" in m])
                for ms in per_seed]
      if all(len(p) for p in points):
        # Seeds may have been evaluated at other steps: each is read at the steps of
        # the one with the fewest points (linear interpolation).
        steps = min(points, key=len)[:, 0]
        values = np.array([np.interp(steps, p[:, 0], p[:, 1]) for p in points])
        curves.setdefault(key, {})[key_] = (steps * bs, values)
  if not curves:
    return None
  colours = plt.cm.viridis(np.linspace(0, 0.9, len(run_dirs)))
  panels = {f"{key} (validation grasps)": [
      (f"batch {k}" if batch_size is None else str(k), pairs / 1000, values.mean(0),
       (values.min(0), values.max(0)), {"color": colour})
      for colour, (k, (pairs, values)) in zip(colours, per_bs.items())]
      for key, per_bs in curves.items()}
  return plots.curve_panels(panels, path, f"{title}: mean over seeds, band = lowest to "
                            "highest seed")


def _values(summaries, key):
  return {bs: [r[key] for r in runs] for bs, runs in summaries.items() if key in runs[0]}


def halfwidths_of(summaries, key):
  """{batch: [95% CI half-width per seed]} from the `<key>_ci_low/high` summary entries."""
  return {bs: [(r[f"{key}_ci_high"] - r[f"{key}_ci_low"]) / 2 for r in runs]
          for bs, runs in summaries.items() if f"{key}_ci_low" in runs[0]}


def contrast_group(runs: Sequence[Mapping[str, float]], key: str) -> tuple[list, list]:
  """(values per run, 95% half-widths per run) of `runs` on `key`: one group of
  claims.contrast or claims.mean_interval."""
  return [r[key] for r in runs], halfwidths_of({0: runs}, key).get(0, [])


def cell_text(summaries, bs: int, key: str, fmt: str = "{:.1f}") -> str:
  """`mean ± std` over seeds, then the 95% interval of the mean where the runs have
  bootstrap intervals (claims.mean_interval: seed spread plus test-grasp noise), within
  [0, 100]: every figure with a bootstrap interval is an accuracy in %."""
  values = [r[key] for r in summaries[bs]]
  text = fmt.format(np.mean(values))
  if len(values) > 1:
    text += f" ± {fmt.format(np.std(values, ddof=1))}"
  halfwidths = halfwidths_of({bs: summaries[bs]}, key).get(bs)
  if halfwidths:
    low, high = claims.mean_interval(values, halfwidths, claims.PERCENT)
    text += f" [{fmt.format(low)}, {fmt.format(high)}]"
  return text
