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

from cttp_jax.rundir import io_util
from cttp_jax.evaluation import plots
from experiments import claims
from experiments import common
from experiments import reports

# The paper's batch-size figure as docs/paper_settings.md §3 reports it (top-1 %).
PAPER_ACROSS_AT = {"unseen_grasps": {256: 57.0}, "unseen_tools": {256: 73.0}}
PAPER_ACROSS_BAND = (80.0, 85.0)  # Up to batch 128.
# The paper's headline chart (batch 128, its own protocol): within / across, top-1 %.
PAPER_CHART = {"unseen_grasps": (93.0, 85.0), "unseen_tools": (99.5, 94.0)}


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


# BatchNorm-statistics variants a sweep reports: the run's own, then those prefixed in summaries.
VARIANTS = (("", "per-sensor BN statistics (kept in training)"),
            ("shared/", "shared BN statistics (the paper's literal setting)"))
SETTINGS = ("unseen_grasps", "unseen_tools")


def claim_results(summaries: Mapping[int, Sequence[Mapping[str, float]]]) -> dict[str, dict]:
  """The paper's two claims, per setting and BatchNorm variant, as claims.compare_largest
  results: 'within rises' (the largest batch above the others) and 'across drops'
  (the largest batch below them)."""
  out = {}
  for prefix, _ in VARIANTS:
    for setting in SETTINGS:
      for kind, sign, claim in (("within", +1, "within rises"), ("across", -1, "across drops")):
        key = f"{prefix}{setting}/{kind}"
        values = reports._values(summaries, key)
        if len(values) >= 2:
          out[f"{prefix}{setting}/{claim}"] = claims.compare_largest(
              values, reports.halfwidths_of(summaries, key), sign)
  return out


def _claim_sentence(name: str, result: Mapping[str, Any]) -> str:
  return (f"{name}: {result['largest_mean']:.1f}% at batch {result['largest_batch']} against "
          f"{result['smaller_mean']:.1f}% over the smaller batches (difference "
          f"{result['difference']:+.1f} points, standard error {result['standard_error']:.1f}): "
          f"**{result['verdict']}**.")


def verdict(summaries: Mapping[int, Sequence[Mapping[str, float]]]) -> list[str]:
  """Plain sentences: each half of the paper's claim, reproduced / not detected / contradicted."""
  found = claim_results(summaries)
  lines = []
  for prefix, title in VARIANTS:
    for setting in SETTINGS:
      name = setting.replace("_", " ")
      rises, drops = found.get(f"{prefix}{setting}/within rises"), found.get(
          f"{prefix}{setting}/across drops")
      if rises is None:
        continue
      lines.append(f"{name.capitalize()}, {title}. " + _claim_sentence(
          "Paper: within-sensor accuracy rises with batch size. Measured", rises) + " " +
          _claim_sentence("Paper: across-sensor accuracy drops at the largest batch (from "
                          f"{PAPER_ACROSS_BAND[0]:.0f}-{PAPER_ACROSS_BAND[1]:.0f}% to "
                          f"~{PAPER_ACROSS_AT[setting][256]:.0f}%). Measured", drops))
  agg = reports.aggregate(summaries)
  sizes = sorted(agg)
  if "unseen_grasps/mixing_z" in agg[sizes[0]]:
    fmt = lambda key, bs, f: f"{f.format(agg[bs][key][0])} ± {f.format(agg[bs][key][1])}"
    lines.append(
        "Alignment (unseen grasps, z, per-sensor BN; mean ± std over seeds): sensor mixing "
        + ", ".join(f"{fmt('unseen_grasps/mixing_z', bs, '{:.2f}')} at {bs}" for bs in sizes)
        + "; modality gap "
        + ", ".join(f"{fmt('unseen_grasps/modality_gap_z', bs, '{:.3f}')} at {bs}" for bs in sizes)
        + ".")
  summary = [f"{claim.replace('/', ' ').replace('_', ' ')} — {r['verdict']}"
             for claim, r in found.items() if not claim.startswith("shared/")]
  if summary:  # A single batch size has no claim to sum up.
    lines.append("In one line: " + "; ".join(summary) + " (per-sensor BN).")
  return lines


def accuracy_table(summaries: Mapping[int, Sequence[Mapping[str, float]]], prefix: str = "",
                   paper_column: bool = True) -> list[str]:
  """Markdown rows: per batch size and BatchNorm mode, within / across on unseen grasps
  and tools (`prefix` 'paper/' for the paper's protocol), beside the paper's figure."""
  agg = reports.aggregate(summaries)
  cell = lambda bs, k: reports.cell_text(summaries, bs, k)
  head = ("| batch | BN | unseen grasps within | unseen grasps across | unseen tools within | "
          "unseen tools across |" + (" paper across (grasps / tools) |" if paper_column else ""))
  lines = [head, "|" + "---|" * (7 if paper_column else 6)]
  for bs in sorted(agg):
    paper = (f"{PAPER_ACROSS_AT['unseen_grasps'][256]:.0f} / {PAPER_ACROSS_AT['unseen_tools'][256]:.0f}"
             if bs == 256 else f"{PAPER_ACROSS_BAND[0]:.0f}-{PAPER_ACROSS_BAND[1]:.0f}"
             if bs <= 128 else "-")
    for mode, bn in (("", "per-sensor"), ("shared/", "shared")):
      keys = [f"{mode}{prefix}{setting}/{kind}" for setting in SETTINGS
              for kind in ("within", "across")]
      if keys[0] not in agg[bs]:
        continue
      lines.append(f"| {bs} | {bn} | " + " | ".join(cell(bs, k) if k in agg[bs] else "-"
                                                    for k in keys)
                   + (f" | {paper} |" if paper_column else " |"))
  return lines


def paper_protocol_section(summaries: Mapping[int, Sequence[Mapping[str, float]]]) -> list[str]:
  """The figures of the authors' own probe protocol (evaluators/paper_probe.py) beside
  their chart, and what leaks in it; empty when the runs were not evaluated with it."""
  agg = reports.aggregate(summaries)
  sizes = sorted(agg)
  if "paper/unseen_grasps/within" not in agg[sizes[0]]:
    return []
  leak = agg[sizes[0]].get("paper/unseen_tools/leaked_test_share", (float("nan"),))[0]
  lines = ["## Under the paper's probe protocol", "",
           "The authors' probe, step by step (cttp_jax/evaluation/evaluators/paper_probe.py): "
           "5,000 random train rows per sensor (config.evals.paper_probe.train_rows; fewer in "
           "the tiny preset), their row order and dropped partial batches, "
           "20 epochs in order at 3e-4, torch's init; for unseen tools, unseen_tools_test cut "
           "80 / 10 / 10 in their order, so that "
           f"{leak:.0f} % of the tested rows are grasps whose other finger is among the probe's "
           "training rows. Their chart (batch 128): unseen grasps "
           f"{PAPER_CHART['unseen_grasps'][0]:g} within / {PAPER_CHART['unseen_grasps'][1]:g} "
           f"across, unseen tools {PAPER_CHART['unseen_tools'][0]:g} / "
           f"{PAPER_CHART['unseen_tools'][1]:g} (real data; ours are simulated).", ""]
  lines += accuracy_table(summaries, "paper/", paper_column=False)
  if "paper/unseen_tools_grasp_clean/across" in agg[sizes[0]]:
    cell = lambda bs, k: reports.cell_text(summaries, bs, k)
    lines += ["", "The same protocol on unseen tools with its 80 / 10 / 10 cut made between "
              "grasps (no tested grasp seen through its other finger), per-sensor statistics:", "",
              "| batch | tools within (grasp-clean) | tools across (grasp-clean) | tools within "
              "(leaky, theirs) | tools across (leaky, theirs) |", "|---|---|---|---|---|"]
    for bs in sizes:
      lines.append(f"| {bs} | " + " | ".join(cell(bs, f"paper/{k}") for k in (
          "unseen_tools_grasp_clean/within", "unseen_tools_grasp_clean/across",
          "unseen_tools/within", "unseen_tools/across")) + " |")
  return lines + [""]


def _difference_text(plus, minus, key: str) -> str:
  """'+4.9 (s.e. 4.4, higher)': one run group's mean minus another's on `key`, with the
  words of claims: a difference counts beyond twice its standard error."""
  d, se = claims.contrast([reports.contrast_group(plus, key)],
                          [reports.contrast_group(minus, key)])
  word = {1: "higher", -1: "lower", 0: "no difference detected"}[claims.detected(d, se)]
  return f"{d:+.1f} (s.e. {se:.1f}, {word})"


def equal_steps_lines(arm: Mapping[int, Sequence[Mapping[str, float]]],
                      main: Mapping[int, Sequence[Mapping[str, float]]],
                      info: Mapping[str, Any], meta: Mapping[str, Any]) -> list[str]:
  """For an arm under batch R's steps beside a main arm under fixed examples: each of its
  batches against R at the same steps (is it the batch?), and against the same batch in
  the main arm (what the steps alone change), per-sensor statistics. Empty otherwise."""
  ref = meta.get("reference_batch")
  if (info.get("schedule") != "steps" or meta.get("schedule", "examples") != "examples"
      or ref not in main or any(info["steps"][bs] != meta["steps"][ref] for bs in arm)):
    return []
  keys = [f"{setting}/{kind}" for setting in SETTINGS for kind in ("across", "within")]
  text = lambda plus, minus: "; ".join(
      f"{key.replace('/', ' ').replace('_', ' ')} {_difference_text(plus, minus, key)}"
      for key in keys)
  lines = []
  for bs in sorted(arm):
    if bs == ref:
      continue
    lines.append(f"Batch {bs} against batch {ref} at the same {meta['steps'][ref]} steps: "
                 f"{text(arm[bs], main[ref])}.")
    if bs in main:
      lines.append(f"Batch {bs} at {info['steps'][bs]} steps against its own "
                   f"{meta['steps'][bs]} in the main arm: {text(arm[bs], main[bs])}.")
  return lines


def arm_section(name: str, summaries: Mapping[int, Sequence[Mapping[str, float]]],
                meta: Mapping[str, Any],
                main: Mapping[int, Sequence[Mapping[str, float]]] | None = None) -> list[str]:
  """A further arm of the sweep (another setting or schedule) beside the main one
  (`main`: its summaries, for the equal-steps contrasts of a 'steps' arm)."""
  info = meta["arms"][name]
  length = ", ".join(f"batch {bs}: {info['steps'][bs]} steps, {info['examples_per_run'][bs]:,} "
                     "pairs" for bs in sorted(info["steps"]))
  lines = [f"## Arm `{name}`: `{info['train_config']}`, schedule '{info['schedule']}'", "",
           f"{length}; the same seeds and evaluation as the main arm.", ""]
  lines += accuracy_table(summaries)
  lines += [""] + [f"- {line}" for line in verdict(summaries)]
  steps = equal_steps_lines(summaries, main or {}, info, meta)
  if steps:
    lines += ["", "At equal steps (per-sensor BN; difference in points, its standard error, "
              "and whether it is beyond twice that):", ""] + [f"- {line}" for line in steps]
  return lines + [""]


def markdown_report(summaries: Mapping[int, Sequence[Mapping[str, float]]], meta: Mapping[str, Any],
                    plots: Mapping[str, str],
                    arms: Mapping[str, Mapping[int, Sequence[Mapping[str, float]]]] | None = None
                    ) -> str:
  """The sweep's report: the main arm's tables and verdicts, the paper protocol's
  figures, each further arm's section, the figures."""
  agg = reports.aggregate(summaries)
  sizes = sorted(agg)
  seeds = agg[sizes[0]]["unseen_grasps/within"][2]
  cell = lambda bs, k, fmt="{:.1f}": reports.cell_text(summaries, bs, k, fmt)
  if meta.get("schedule", "examples") == "steps":
    length = (f"Schedule 'steps': every run took {meta['steps'][sizes[0]]} optimiser steps (those "
              f"of batch {meta['reference_batch']} over {meta['examples_per_run']:,} pairs), so "
              f"larger batches saw more pairs")
  else:
    pairs = lambda bs: "({:,} pairs)".format(meta["steps"][bs] * bs)
    length = (f"Every run was given {meta['examples_per_run']:,} training pairs and saw whole "
              f"batches of them: batch {sizes[0]} took {meta['steps'][sizes[0]]} steps "
              f"{pairs(sizes[0])}" + (f", batch {sizes[-1]} {meta['steps'][sizes[-1]]} "
                                      f"{pairs(sizes[-1])}" if len(sizes) > 1 else ""))
  lines = [f"# CTTP batch-size sweep ({meta['preset']} preset)", "",
           *([common.provenance_markdown(meta["provenance"]), ""] if "provenance" in meta else []),
           f"Dataset: `{meta['dataset']}` ({meta['source']} data); training config "
           f"`{meta.get('train_config', meta['preset'])}`. {length}; "
           f"{seeds} seed(s) per batch size ({', '.join(str(s) for s in meta['seeds'])}); "
           f"linear probe on h with lr {meta['probe']['learning_rate']}, "
           f"{meta['probe']['epochs']} epochs, batch {meta['probe']['batch_size']}.", "",
           "## Tool classification (top-1 %) beside the paper", "",
           "Each cell: mean ± standard deviation over seeds [95% interval of the mean, from the "
           "seed spread and a bootstrap over test grasps (both fingers of a grasp together)]. "
           "BN: the BatchNorm running statistics the encoder is evaluated with.", ""]
  lines += accuracy_table(summaries)
  chance = agg[sizes[0]]
  lines += ["", f"Chance: {chance['unseen_grasps/chance'][0]:.1f}% (9 tools), "
            f"{chance['unseen_tools/chance'][0]:.1f}% (3 tools). The paper reports within-sensor "
            "accuracy rising with batch size; docs/paper_settings.md §3 gives its across-sensor figures.", "",
            "## Alignment and discrimination (unseen grasps test, z unless noted)", "",
            "| batch | retrieval R@1 (%) | sensor mixing (z) | sensor mixing (h) | tool purity h (%) "
            "| alignment | modality gap | insertion proxy /30 | NN same tool (%) "
            "| NN near pose, other tool (%) |", "|---|---|---|---|---|---|---|---|---|---|"]
  optional = lambda bs, k, fmt="{:.1f}": cell(bs, k, fmt) if k in agg[bs] else "-"
  for bs in sizes:
    lines.append(f"| {bs} | {cell(bs, 'unseen_grasps/retrieval_R@1')} | "
                 f"{cell(bs, 'unseen_grasps/mixing_z', '{:.2f}')} | "
                 f"{cell(bs, 'unseen_grasps/mixing_h', '{:.2f}')} | "
                 f"{cell(bs, 'unseen_grasps/tool_purity_h')} | "
                 f"{cell(bs, 'unseen_grasps/alignment_z', '{:.3f}')} | "
                 f"{cell(bs, 'unseen_grasps/modality_gap_z', '{:.3f}')} | "
                 f"{optional(bs, 'insertion_successes')} | "
                 f"{optional(bs, 'partners/same_tool')} | "
                 f"{optional(bs, 'partners/near_pose_other_tool')} |")
  gallery = int(chance["unseen_grasps/gallery_size"][0])
  lines += ["", f"Retrieval is on a fixed gallery of {gallery} pairs (chance R@1 {100 / gallery:.1f}%). "
            "Sensor mixing is the share of each embedding's 10 nearest neighbours that come from "
            "the other sensor, divided by its value for perfectly mixed sensors (1 = mixed, 0 = "
            "separated). Tool purity is leave-one-out 10-NN tool accuracy. NN: each frame's "
            "nearest frame of the other sensor (whole test split, z) is of the same tool, or "
            "of another tool at a near pose (y, z within 3.5 mm, theta within 3 degrees)"
            + (f"; a random frame gives {chance['partners/chance_same_tool'][0]:.1f}% and "
               f"{chance['partners/chance_near_pose_other_tool'][0]:.1f}%"
               if "partners/chance_same_tool" in chance else "") + ".", "",
            "## Does the trade-off appear?", ""]
  lines += [f"- {line}" for line in verdict(summaries)]
  lines += ["", "Each claim compares the largest batch with the mean over the smaller batches; "
            "the difference counts only beyond twice its standard error (the seed spread plus the "
            "bootstrap variance over test grasps). Per-sensor BN statistics renormalise each "
            "sensor with statistics of its own frames (test-time adaptation); shared statistics "
            "are one set for both sensors, as the authors' single torch encoder has."]
  lines += [""] + paper_protocol_section(summaries)
  for name, arm in (arms or {}).items():
    lines += arm_section(name, arm, meta, summaries)
  lines += ["", "Caveats, in plain words:",
            f"- This is {meta['source']} data at {meta['preset']} scale: {meta['examples_per_run']:,} "
            "pairs per run, a small ResNet at low resolution (see the config), not the authors' "
            "ResNet-50 at 224 for 100 epochs on the real data.",
            "- Holding the examples seen fixed (as the paper's epochs do) gives large batches "
            "far fewer optimiser steps; where that under-trains them (the learning curves show it), "
            "that alone can lower every figure at batch 256 independently of the "
            "negatives-to-positives ratio.",
            "- The simulator was tuned for physical fidelity (image statistics, geometry), never "
            "for this result.", "",
            "## Figures", ""]
  for title, rel in plots.items():
    lines.append(f"![{title}]({rel})")
  lines.append("")
  return "\n".join(lines)
