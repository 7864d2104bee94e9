"""The transfer diagnostics' report (experiments/transfer_diagnostics/run.py)."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from experiments import common

KEYS = ("unseen_grasps/within", "unseen_grasps/across", "unseen_tools/within",
        "unseen_tools/across")


def _row(name: str, figures: Mapping[str, float] | None, keys=KEYS) -> str:
  cells = [f"{figures[k]:.1f}" if figures and k in figures else "-" for k in keys]
  return f"| {name} | " + " | ".join(cells) + " |"


def run_section(found: Mapping[str, Any]) -> list[str]:
  """One run's tables."""
  lines = [f"## `{found['run']}` (step {found['step']}, its own statistics: "
           f"{found['bn_stats']})", "",
           "Linear probe on h, validation data, % (chance 11.1 on unseen grasps, 33.3 on "
           "unseen tools).", "",
           "| features | grasps within | grasps across | tools within | tools across |",
           "|---|---|---|---|---|", _row("own statistics", found["own"])]
  if "shared" in found:
    lines += [_row("one shared set", found["shared"]),
              _row("shared, h standardised per sensor and channel", found["shared_standardised"]),
              _row("own, h standardised per sensor and channel", found["own_standardised"]),
              "| shared, the other sensor mapped affinely (ridge on train pairs) | - | "
              f"{found['shared_affine']['unseen_grasps/across']:.1f} | - | "
              f"{found['shared_affine']['unseen_tools/across']:.1f} |", ""]
    lines += ["Per-sensor statistics in some layers only (layers in call order; the rest "
              "shared):", "", "| layers with per-sensor statistics | grasps across | grasps "
              "within | tools across |", "|---|---|---|---|"]
    for p in found["partial"]:
      where = ("none" if p["layers"] == 0 else "all" if p["layers"] == p["of"] else
               f"the {'first' if p['order'] == 'per-sensor first' else 'last'} {p['layers']} of {p['of']}")
      lines.append(f"| {where} | {p['unseen_grasps/across']:.1f} | "
                   f"{p['unseen_grasps/within']:.1f} | {p['unseen_tools/across']:.1f} |")
    gaps = sorted(found["layers"], key=lambda g: -g["mean_gap"])
    lines += ["", "The BatchNorm layers whose running statistics differ most between the sensors "
              "(mean over channels of |mean_B - mean_G| / pooled std; |log variance ratio|):", "",
              "| layer (call order) | mean gap | log variance ratio |", "|---|---|---|"]
    order = {g["layer"]: i for i, g in enumerate(found["layers"])}
    for g in gaps[:8]:
      lines.append(f"| {g['layer']} ({order[g['layer']] + 1} of {len(order)}) | "
                   f"{g['mean_gap']:.2f} | {g['log_var_ratio']:.2f} |")
  lines.append("")  # After the last table, whichever (one set of statistics: the first).
  lines += ["Unseen tools, per tool and direction (%):", ""]
  names = found.get("tool_names") or []
  for mode, table in found["tools_per_tool"].items():
    tools = sorted({t for d in table.values() for t in d}, key=int)
    label = lambda t: names[int(t)] if int(t) < len(names) else f"tool {t}"
    lines += [f"{mode} statistics:", "", "| direction | " + " | ".join(label(t) for t in tools)
              + " |", "|---|" + "---|" * len(tools)]
    for direction, per in table.items():
      lines.append(f"| {direction} | " + " | ".join(f"{per.get(t, float('nan')):.1f}" for t in tools)
                   + " |")
    lines.append("")
  lines += ["Unseen tools' nearest other-sensor frame (z, both validation halves), %:", "",
            "| statistics | same tool | other tool at a near pose | near pose, any tool | "
            "chance same tool |", "|---|---|---|---|---|"]
  for mode, p in found["tools_partners"].items():
    lines.append(f"| {mode} | {p['partners/same_tool']:.1f} | "
                 f"{p['partners/near_pose_other_tool']:.1f} | {p['partners/near_pose']:.1f} | "
                 f"{p['partners/chance_same_tool']:.1f} |")
  lines += ["", "Unseen tools with the probe trained on a share of its training half's grasps "
            "(within / across, %):", "", "| statistics | " + " | ".join(
                f"{s} of the grasps" for s in next(iter(found["tools_train_share"].values())))
            + " |", "|---|" + "---|" * len(next(iter(found["tools_train_share"].values())))]
  for mode, curve in found["tools_train_share"].items():
    lines.append(f"| {mode} | " + " | ".join(f"{v['within']:.1f} / {v['across']:.1f}"
                                             for v in curve.values()) + " |")
  return lines + [""] + curves_section(found.get("curves") or {})


def curves_section(curves: Mapping[str, Sequence[Sequence[float]]]) -> list[str]:
  """The logged validation curves at their first, middle and last step; empty if none."""
  if not curves:
    return []
  lines = ["Over training (the validation subset logged in training, metrics.jsonl; alignment: "
           "mean squared distance between the sensors' unit-length z of one touch, 0 = paired, "
           "2 = orthogonal), value at step:", "", "| curve | first | middle | last |",
           "|---|---|---|---|"]
  for key, points in curves.items():
    picks = [points[0], points[len(points) // 2], points[-1]]
    fmt = "{:.2f}" if key.endswith("alignment_z") else "{:.1f}"
    lines.append(f"| {key} | " + " | ".join(f"{fmt.format(v)} ({int(s)})" for s, v in picks)
                 + " |")
  return lines + [""]


def has_curve_plot(found: Sequence[Mapping[str, Any]]) -> bool:
  """Whether the runs get transfer_curves.png: each logged curves, and all at one batch size
  (their pairs seen then share one axis)."""
  return len({f.get("batch_size") for f in found}) == 1 and all(f.get("curves") for f in found)


def markdown_report(found: Sequence[Mapping[str, Any]], head: Mapping[str, Any]) -> str:
  lines = ["# Transfer diagnostics: one set of statistics, and unseen tools", "",
           common.provenance_markdown(head), "",
           "Every figure is on validation data (unseen_grasps_val; for unseen tools, probes "
           "trained on one half of unseen_tools_val's grasps and tested on the other).", ""]
  for f in found:
    lines += run_section(f)
  if has_curve_plot(found):
    lines += ["![Learning curves per run](transfer_curves.png)", ""]
  return "\n".join(lines) + "\n"
