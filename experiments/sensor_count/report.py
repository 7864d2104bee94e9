"""The sensor-count study's analysis: verdicts in plain words, tables, plots.

Two questions, each answered per setting (unseen grasps, unseen tools) on the
paper's pair, Bubble <-> GelSlim, with standard errors from the seed spread and
the test-grasp bootstrap (experiments/claims.py):

  third sensor   all_three - bubble_gelslim, within and across sensors:
                 "better" or "worse" when the difference exceeds 2 se,
                 else "no difference detected at this noise level";
  bridge         digit_bridge across sensors, never trained on a Bubble-GelSlim
                 pair: "transfer detected" when the 95% interval of its mean lies
                 above chance, else "not detected"; and its difference from the
                 directly trained bubble_gelslim, judged as above.
"""

from __future__ import annotations

import os
from typing import Any, Mapping, Sequence

import numpy as np

from data_prep import sensors as sensors_lib
from cttp_jax.evaluation import pair_matrix
from cttp_jax.evaluation import plots as plots_lib
from cttp_jax.evaluation.evaluators import sensor_pairs
from experiments import claims
from experiments import common
from experiments import reports

SETTINGS = ("unseen_grasps", "unseen_tools")
KINDS = ("within", "across")
BETTER, WORSE = "better", "worse"
NO_DIFFERENCE = "no difference detected at this noise level"
TRANSFER, NO_TRANSFER = "transfer detected (above chance)", "not detected (not above chance)"
BASE, ALL, BRIDGE = "bubble_gelslim", "all_three", "digit_bridge"


def compare(summaries, plus: str, minus: str, key: str) -> dict[str, Any]:
  """plus - minus on figure `key`, its standard error and the word for it."""
  difference, se = claims.contrast([reports.contrast_group(summaries[plus], key)],
                                   [reports.contrast_group(summaries[minus], key)])
  word = {1: BETTER, -1: WORSE, 0: NO_DIFFERENCE}[claims.detected(difference, se)]
  return {"difference": difference, "standard_error": se, "verdict": word,
          "plus": plus, "minus": minus, "key": key}


def above_chance(summaries, name: str, setting: str) -> dict[str, Any]:
  key = f"{setting}/across"
  values, halfwidths = reports.contrast_group(summaries[name], key)
  low, high = claims.mean_interval(values, halfwidths, claims.PERCENT)
  chance = float(summaries[name][0][f"{setting}/chance"])
  return {"mean": float(np.mean(values)), "interval": [low, high], "chance": chance,
          "verdict": TRANSFER if low > chance else NO_TRANSFER}


def verdicts(summaries: Mapping[str, Sequence[Mapping[str, float]]]) -> dict[str, Any]:
  """The two questions' answers (module docstring) for the models that ran."""
  out: dict[str, Any] = {}
  for setting in SETTINGS:
    if BASE in summaries and ALL in summaries:
      for kind in KINDS:
        out[f"third_sensor/{setting}/{kind}"] = compare(summaries, ALL, BASE, f"{setting}/{kind}")
    if BRIDGE in summaries:
      out[f"bridge/{setting}/above_chance"] = above_chance(summaries, BRIDGE, setting)
      if BASE in summaries:
        out[f"bridge/{setting}/vs_direct"] = compare(summaries, BRIDGE, BASE, f"{setting}/across")
  return out


def _sentence(result: Mapping[str, Any], what: str) -> str:
  return (f"{what}: {result['plus']} minus {result['minus']} = {result['difference']:+.1f} "
          f"points (standard error {result['standard_error']:.1f}): **{result['verdict']}**.")


def verdict_lines(found: Mapping[str, Any]) -> list[str]:
  lines = []
  for setting in SETTINGS:
    name = setting.replace("_", " ")
    for kind in KINDS:
      r = found.get(f"third_sensor/{setting}/{kind}")
      if r:
        lines.append(_sentence(r, f"Third sensor, {name}, Bubble <-> GelSlim {kind}-sensor "
                                  "accuracy"))
    r = found.get(f"bridge/{setting}/above_chance")
    if r:
      lines.append(f"Bridge, {name}: digit_bridge's Bubble <-> GelSlim across-sensor accuracy is "
                   f"{r['mean']:.1f}% [{r['interval'][0]:.1f}, {r['interval'][1]:.1f}] against "
                   f"chance {r['chance']:.1f}%: **{r['verdict']}**.")
    r = found.get(f"bridge/{setting}/vs_direct")
    if r:
      lines.append(_sentence(r, f"Bridge against direct training, {name}, across"))
  return lines


def mean_matrix(summaries, name: str, sensors: Sequence[str], setting: str,
                metric: str = "acc") -> dict[str, Any]:
  """A pair_matrix matrix of one sensor_pairs figure: the mean over seeds and, where the
  runs have bootstrap intervals, the 95% interval of the mean (claims.mean_interval)."""
  cells = {}
  for src in sensors:
    for dst in sensors:
      key = sensor_pairs.summary_key(setting, metric, src, dst)
      if key not in summaries[name][0]:
        continue
      values, halfwidths = reports.contrast_group(summaries[name], key)
      interval = (list(claims.mean_interval(values, halfwidths, claims.PERCENT))
                  if halfwidths else None)  # Normal approximation, shown within 0-100%.
      cells[src, dst] = (float(np.mean(values)), interval)
  label = {"acc": "tool accuracy (%)", "R@1": "retrieval R@1 on z (%)"}[metric]
  return pair_matrix.matrix(
      cells, sensors, sensors, name=metric, label=label, value=lambda c: c[0] / 100,
      interval=(lambda c: [v / 100 for v in c[1]]) if metric == "acc" else None, scale=100.0)


def plots(summaries, model_sensors: Mapping[str, Sequence[str]],
          run_dirs: Mapping[str, Sequence[str]], workdir: str) -> dict[str, str]:
  """The Bubble <-> GelSlim bars, the learning curves and each model's K x K heat maps
  (unseen grasps): {title: file name in workdir}."""
  agg = reports.aggregate(summaries)
  out = {"Bubble <-> GelSlim": os.path.basename(plots_lib.grouped_accuracy_bars(
      agg, os.path.join(workdir, "sensor_count_bg.png"),
      "Bubble <-> GelSlim tool accuracy by model (linear probe on h)"))}
  batch = summaries[next(iter(summaries))][0]["batch_size"]
  curves = reports.plot_learning_curves(
      {n: d for n, d in run_dirs.items() if n in summaries},
      os.path.join(workdir, "sensor_count_curves.png"), batch_size=batch,
      title="Learning curves per model (Bubble <-> GelSlim)")
  if curves:
    out["Learning curves"] = os.path.basename(curves)
  for name, sensors in model_sensors.items():
    if name not in summaries:
      continue
    matrices = [mean_matrix(summaries, name, sensors, "unseen_grasps", m) for m in ("acc", "R@1")]
    path = os.path.join(workdir, f"sensor_count_pairs_{name}.png")
    pair_matrix.heatmaps(matrices, path, f"{name}, unseen grasps (mean of "
                         f"{len(summaries[name])} seeds)",
                         axis_labels=[("probe trained on", "tested on"), ("query", "gallery")])
    out[f"{name}: every pair"] = os.path.basename(path)
  return out


def markdown_report(summaries, model_sensors: Mapping[str, Sequence[str]],
                    found: Mapping[str, Any], meta: Mapping[str, Any],
                    figures: Mapping[str, str]) -> str:
  cell = lambda name, key, fmt="{:.1f}": reports.cell_text(summaries, name, key, fmt)
  seeds = len(meta["seeds"])
  lines = [
      "# The sensor-count study: more than two sensors, and the DIGIT as a bridge", "",
      *([common.provenance_markdown(meta["provenance"]), ""] if "provenance" in meta else []),
      f"Command: `{meta['command']}`; preset {meta['preset']} (training config "
      f"{meta['train_config']}), {seeds} seed(s) per model, data: "
      f"{'**simulated**' if meta['source'] == 'simulator' else meta['source']} "
      f"({meta['dataset']['name']}/{meta['dataset']['config']} {meta['dataset']['version']}). "
      f"Wall time {meta['wall_s'] / 60:.1f} min.", "",
      ("Every model encoded the same number of sensor images: the three-sensor models made "
       f"{meta['epochs_three_sensors']:g} passes over the train split, the two-sensor model "
       "3/2 as many." if meta.get("budget", "images") == "images" else
       "Every model took the same steps (budget 'steps'): "
       f"{1.5 * meta['epochs_three_sensors']:g} passes over the train split, so the "
       "three-sensor models encoded 3/2 the images.")
      + " Cells: mean ± std over seeds [95% interval of the mean, from the seed "
      "spread and the test-grasp bootstrap].", "",
      "## Verdicts", "", *[f"- {line}" for line in verdict_lines(found)], "",
      "## Bubble <-> GelSlim", "",
      "| model | sensors | steps | grasps within | grasps across | tools within | "
      "tools across | retrieval R@1 (z) |",
      "|---|---|---|---|---|---|---|---|"]
  for name, sensors in model_sensors.items():
    if name not in summaries:
      continue
    lines.append(f"| {name} | {', '.join(sensors_lib.title(s) for s in sensors)} | "
                 f"{summaries[name][0]['steps']} | "
                 + " | ".join(cell(name, f"{s}/{k}") for s in SETTINGS for k in KINDS)
                 + f" | {cell(name, 'retrieval/z_R@1')} |")
  chance = summaries[next(iter(summaries))][0]
  lines += ["", f"Chance: {chance['unseen_grasps/chance']:.1f}% (unseen grasps), "
            f"{chance['unseen_tools/chance']:.1f}% (unseen tools).", ""]
  for name, sensors in model_sensors.items():
    if name not in summaries:
      continue
    for setting in SETTINGS:
      lines += [f"## {name}: every pair, {setting.replace('_', ' ')}", "",
                "Tool accuracy (%; row: the probe's training sensor, column: its test sensor; "
                "mean over seeds [95% interval of the mean]):", "",
                pair_matrix.markdown_table(mean_matrix(summaries, name, sensors, setting)), "",
                "Retrieval R@1 on z (%; row: query sensor, column: gallery sensor; mean over "
                "seeds):", "",
                pair_matrix.markdown_table(mean_matrix(summaries, name, sensors, setting, "R@1"),
                                           "query \\ gallery"), ""]
  lines += ["## Figures", ""]
  lines += [f"![{title}]({path})" for title, path in figures.items()]
  return "\n".join(lines) + "\n"
