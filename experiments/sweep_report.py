"""Batch-size sweep analysis: aggregation, plots and the report.

The paper's finding (docs/paper_settings.md §3): within-sensor accuracy rises with batch
size while cross-sensor accuracy holds at 80-85% up to 128 and falls to about
57% (unseen grasps) and 73% (unseen tools) at 256. Here each figure is
measured (per run by cttp_jax.evaluation.registry.summarise), and the report
says in words whether the same trade-off appears.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
import numpy as np

from cttp_jax import io_util
from cttp_jax.evaluation import plots

# The paper's batch-size figure as docs/paper_settings.md §3 reports it (top-1 %).
PAPER_ACROSS_AT = {"unseen_grasps": {256: 57.0}, "unseen_tools": {256: 73.0}}
PAPER_ACROSS_BAND = (80.0, 85.0)  # Up to batch 128.


def aggregate(summaries: Mapping[int, Sequence[Mapping[str, float]]]) -> dict[int, dict[str, tuple]]:
  """{batch size: [summary per seed]} -> {batch size: {metric: (mean, std, n)}}."""
  out = {}
  for bs, runs in sorted(summaries.items()):
    out[bs] = {k: (float(np.mean([r[k] for r in runs])), float(np.std([r[k] for r in runs])),
                   len(runs)) for k in runs[0]}
  return out


def _mean(agg, bs, key):
  return agg[bs][key][0]


def plot_accuracy_bars(agg: Mapping[int, Mapping[str, tuple]], path: str) -> str:
  """Grouped bars like the paper's batch-size figure, with chance as dotted lines."""
  series = {f"batch {bs}": metrics for bs, metrics in sorted(agg.items())}
  return plots.grouped_accuracy_bars(series, path, "CTTP batch-size sweep: linear probe on h")


def plot_tradeoff(agg: Mapping[int, Mapping[str, tuple]], path: str,
                  setting: str = "unseen_grasps") -> str:
  """Alignment (sensor mixing, retrieval) against discrimination (tool purity)."""
  sizes = sorted(agg)
  x = [_mean(agg, bs, f"{setting}/tool_purity_h") for bs in sizes]
  panels = [("sensor mixing of z (observed / ideal)", f"{setting}/mixing_z"),
            ("cross-sensor retrieval R@1 of z (%)", f"{setting}/retrieval_R@1")]
  fig, axes = plt.subplots(1, 2, figsize=(10, 4))
  for ax, (ylabel, key) in zip(axes, panels):
    y = [_mean(agg, bs, key) for bs in sizes]
    ax.plot(x, y, "-", color="0.7", zorder=1)
    ax.scatter(x, y, c=np.log2(sizes), cmap="viridis", s=60, zorder=2)
    for xi, yi, bs in zip(x, y, sizes):
      ax.annotate(str(bs), (xi, yi), textcoords="offset points", xytext=(5, 5), fontsize=9)
    ax.set_xlabel("tool purity: kNN tool accuracy of h (%)")
    ax.set_ylabel(ylabel)
  gallery = int(_mean(agg, sizes[0], f"{setting}/gallery_size"))
  fig.suptitle(f"Alignment vs discrimination, one point per batch size ({setting.replace('_', ' ')}"
               f" test; retrieval gallery {gallery})")
  fig.tight_layout()
  return io_util.save_figure(fig, path, dpi=120, tight=False)


def _trend(sizes, values) -> float:
  """Correlation of a figure with log2(batch size)."""
  if len(sizes) < 3 or np.std(values) == 0:
    return 0.0
  return float(np.corrcoef(np.log2(sizes), values)[0, 1])


def verdict(agg: Mapping[int, Mapping[str, tuple]]) -> list[str]:
  """Plain sentences: does the paper's trade-off appear on this data?"""
  sizes = sorted(agg)
  largest, rest = sizes[-1], sizes[:-1]
  lines = []
  findings = {}
  for setting in ("unseen_grasps", "unseen_tools"):
    within = [_mean(agg, bs, f"{setting}/within") for bs in sizes]
    across = [_mean(agg, bs, f"{setting}/across") for bs in sizes]
    rises = _trend(sizes, within) > 0.5 and within[-1] > within[0] + 2
    best_rest = max(across[:-1]) if rest else across[-1]
    falls = bool(rest) and across[-1] < best_rest - 5
    findings[setting] = (rises, falls)
    name = setting.replace("_", " ")
    lines.append(
        f"{name.capitalize()}: within-sensor accuracy goes from {within[0]:.1f}% (batch {sizes[0]}) "
        f"to {within[-1]:.1f}% (batch {largest}) — it {'rises' if rises else 'does not clearly rise'} "
        f"with batch size (correlation with log batch {_trend(sizes, within):+.2f}). Across sensors "
        f"it is {across[-1]:.1f}% at batch {largest} against a best of {best_rest:.1f}% below it, so it "
        f"{'falls' if falls else 'does not fall'} at the largest batch "
        f"(paper: {PAPER_ACROSS_BAND[0]:.0f}-{PAPER_ACROSS_BAND[1]:.0f}% up to 128, "
        f"~{PAPER_ACROSS_AT[setting][256]:.0f}% at 256).")
  mixing = [_mean(agg, bs, "unseen_grasps/mixing_z") for bs in sizes]
  gap = [_mean(agg, bs, "unseen_grasps/modality_gap_z") for bs in sizes]
  purity = [_mean(agg, bs, "unseen_grasps/tool_purity_h") for bs in sizes]
  best_mixing = max(mixing[:-1]) if rest else mixing[-1]
  least_gap = min(gap[:-1]) if rest else gap[-1]
  alignment_breaks = bool(rest) and (mixing[-1] < best_mixing - 0.05 or gap[-1] > 1.5 * least_gap)
  lines.append(
      f"Alignment (unseen grasps, z): sensor mixing is {mixing[-1]:.2f} at batch {largest} against "
      f"a best of {best_mixing:.2f} below it, and the modality gap {gap[-1]:.3f} against "
      f"{least_gap:.3f}, so the sensors {'lose' if alignment_breaks else 'keep'} their alignment "
      f"at the largest batch. Tool purity of h goes {purity[0]:.1f}% -> {purity[-1]:.1f}%.")
  both = [s for s, (r, f) in findings.items() if r and f]
  rises = [s for s, (r, _) in findings.items() if r]
  if len(both) == 2:
    lines.append("Verdict: the paper's trade-off appears — larger batches discriminate tools better "
                 "within a sensor while cross-sensor transfer breaks at the largest batch.")
  elif both:
    lines.append(f"Verdict: the trade-off appears only for {both[0].replace('_', ' ')}.")
  elif alignment_breaks and not rises:
    lines.append("Verdict: only half of the paper's trade-off appears on this data: alignment "
                 "between the sensors degrades at the largest batch, but within-sensor "
                 "discrimination does not improve with batch size.")
  else:
    lines.append("Verdict: the paper's trade-off does not appear on this data.")
  return lines


def markdown_report(agg: Mapping[int, Mapping[str, tuple]], meta: Mapping[str, Any],
                    plots: Mapping[str, str]) -> str:
  sizes = sorted(agg)
  seeds = agg[sizes[0]]["unseen_grasps/within"][2]
  cell = lambda bs, k, fmt="{:.1f}": (fmt.format(agg[bs][k][0]) + (
      f" ± {fmt.format(agg[bs][k][1])}" if seeds > 1 else ""))
  lines = [f"# CTTP batch-size sweep ({meta['preset']} preset)", "",
           f"Dataset: `{meta['dataset']}` ({meta['source']} data). Every run saw "
           f"{meta['examples_per_run']:,} training pairs (so batch {sizes[0]} took "
           f"{meta['steps'][sizes[0]]} steps and batch {sizes[-1]} took {meta['steps'][sizes[-1]]}); "
           f"{seeds} seed(s) per batch size; "
           f"linear probe on h with lr {meta['probe']['learning_rate']}, "
           f"{meta['probe']['epochs']} epochs, batch {meta['probe']['batch_size']}.", "",
           "## Tool classification (top-1 %) beside the paper", "",
           "| batch | unseen grasps within | unseen grasps across | unseen tools within | "
           "unseen tools across | paper across (grasps / tools) |",
           "|---|---|---|---|---|---|"]
  for bs in sizes:
    paper = (f"{PAPER_ACROSS_AT['unseen_grasps'][256]:.0f} / {PAPER_ACROSS_AT['unseen_tools'][256]:.0f}"
             if bs == 256 else f"{PAPER_ACROSS_BAND[0]:.0f}-{PAPER_ACROSS_BAND[1]:.0f}"
             if bs <= 128 else "-")
    lines.append(f"| {bs} | {cell(bs, 'unseen_grasps/within')} | {cell(bs, 'unseen_grasps/across')} "
                 f"| {cell(bs, 'unseen_tools/within')} | {cell(bs, 'unseen_tools/across')} | {paper} |")
  chance = agg[sizes[0]]
  lines += ["", f"Chance: {chance['unseen_grasps/chance'][0]:.1f}% (9 tools), "
            f"{chance['unseen_tools/chance'][0]:.1f}% (3 tools). The paper reports within-sensor "
            "accuracy rising with batch size; docs/paper_settings.md §3 gives its across-sensor figures.", "",
            "## Alignment and discrimination (unseen grasps test, z unless noted)", "",
            "| batch | retrieval R@1 (%) | sensor mixing (z) | sensor mixing (h) | tool purity h (%) "
            "| alignment | modality gap | insertion proxy /30 |", "|---|---|---|---|---|---|---|---|"]
  for bs in sizes:
    lines.append(f"| {bs} | {cell(bs, 'unseen_grasps/retrieval_R@1')} | "
                 f"{cell(bs, 'unseen_grasps/mixing_z', '{:.2f}')} | "
                 f"{cell(bs, 'unseen_grasps/mixing_h', '{:.2f}')} | "
                 f"{cell(bs, 'unseen_grasps/tool_purity_h')} | "
                 f"{cell(bs, 'unseen_grasps/alignment_z', '{:.3f}')} | "
                 f"{cell(bs, 'unseen_grasps/modality_gap_z', '{:.3f}')} | "
                 f"{cell(bs, 'insertion_successes', '{:.0f}')} |")
  gallery = int(chance["unseen_grasps/gallery_size"][0])
  lines += ["", f"Retrieval is on a fixed gallery of {gallery} pairs (chance R@1 {100 / gallery:.1f}%). "
            "Sensor mixing is the share of each embedding's 10 nearest neighbours that come from "
            "the other sensor, divided by its value for perfectly mixed sensors (1 = mixed, 0 = "
            "separated). Tool purity is leave-one-out 10-NN tool accuracy.", "",
            "## Does the trade-off appear?", ""]
  lines += [f"- {line}" for line in verdict(agg)]
  lines += ["", "Caveats, in plain words:",
            f"- This is {meta['source']} data at {meta['preset']} scale: {meta['examples_per_run']:,} "
            "pairs per run, a small ResNet at low resolution (see the config), not the authors' "
            "ResNet-50 at 224 for 100 epochs on the real data.",
            "- Holding the examples seen fixed (as the paper's epochs do) gives large batches "
            "far fewer optimiser steps; at demo scale that under-trains them, which alone can "
            "lower every figure at batch 256 independently of the negatives-to-positives ratio.",
            "- The simulator was tuned for physical fidelity (image statistics, geometry), never "
            "for this result.", "",
            "## Figures", ""]
  for title, rel in plots.items():
    lines.append(f"![{title}]({rel})")
  lines.append("")
  return "\n".join(lines)
