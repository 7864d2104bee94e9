"""The negatives ablation's analysis: a verdict per candidate cause, and the report.

The effect to explain is the drop D = across(plain 2S) - across(plain S) of
cross-sensor accuracy from the small batch S to 2S. Each candidate cause has a
contrast R, the accuracy a run at 2S recovers when that one thing is set back
to its value at S (for the loss and the temperature, the change of the drop
itself). With standard errors from the seed spread and the test-grasp
bootstrap (experiments/claims.py):

  supported                         R > 2 se(R): moving it back recovers accuracy;
  ruled out                         a drop is detected (D < -2 se(D)) and even
                                    R + 2 se(R) is below half of it;
  not resolved at this noise level  otherwise (including: no drop detected).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from experiments import claims
from experiments import common
from experiments import reports

SUPPORTED = "supported"
RULED_OUT = "ruled out"
NOT_RESOLVED = "not resolved at this noise level"
SETTINGS = ("unseen_grasps", "unseen_tools")
TEMPERATURES = (0.1, 0.2, 1.0)


def causes(s: int) -> tuple:
  """(cause, [(contrast label, plus variants, minus variants)]) at small batch s."""
  small, large = f"plain_{s}", f"plain_{2 * s}"
  change_of_drop = lambda v_small, v_large: ([v_large, small], [v_small, large])
  return (
      ("negatives per positive", [(f"{2 * s - 2} negatives at {2 * s} - plain {2 * s}",
                                   [f"negatives_{2 * s - 2}_at_{2 * s}"], [large])]),
      ("BatchNorm batch", [(f"BN chunk {s} at {2 * s} - plain {2 * s}",
                            [f"gradcache_{2 * s}_bn_{s}"], [large])]),
      ("steps", [(f"steps of {s} at {2 * s} - plain {2 * s}", [f"steps_of_{s}_at_{2 * s}"],
                  [large])]),
      # Batch S's negatives in number and make-up, against batch S's number alone.
      ("same-pose share of negatives", [(f"blocks of {s} at {2 * s} - {2 * s - 2} negatives "
                                         f"at {2 * s}", [f"blocks_{s}_at_{2 * s}"],
                                         [f"negatives_{2 * s - 2}_at_{2 * s}"])]),
      ("same-sensor negatives", [("drop under clip_infonce - drop under nt_xent",
                                  *change_of_drop(f"clip_infonce_{s}", f"clip_infonce_{2 * s}"))]),
      ("temperature", [(f"drop at t={t} - drop at t=0.5",
                        *change_of_drop(f"temperature_{t}_{s}", f"temperature_{t}_{2 * s}"))
                       for t in TEMPERATURES]),
  )


def judge(drop: float, drop_se: float, recovery: float, se: float) -> str:
  if drop >= -2 * drop_se:
    return NOT_RESOLVED
  if recovery > 2 * se:
    return SUPPORTED
  if recovery + 2 * se < -drop / 2:
    return RULED_OUT
  return NOT_RESOLVED


def _combine(words: Sequence[str]) -> str:
  """Several contrasts of one cause (temperatures): supported if any, ruled out if all."""
  if SUPPORTED in words:
    return SUPPORTED
  return RULED_OUT if words and all(w == RULED_OUT for w in words) else NOT_RESOLVED


def verdicts(summaries: Mapping[str, Sequence[Mapping[str, float]]], s: int) -> dict[str, Any]:
  """{setting: {'drop': ..., cause: {'verdict', 'contrasts': [...]}}} for the causes whose
  variants all ran, on across-sensor accuracy."""
  out = {}
  small, large = f"plain_{s}", f"plain_{2 * s}"
  if small not in summaries or large not in summaries:
    return out
  for setting in SETTINGS:
    key = f"{setting}/across"
    drop, drop_se = claims.contrast([reports.contrast_group(summaries[large], key)],
                                    [reports.contrast_group(summaries[small], key)])
    found = {"drop": {"difference": drop, "standard_error": drop_se}}
    for cause, contrasts in causes(s):
      rows = []
      for label, plus, minus in contrasts:
        if not all(v in summaries for v in (*plus, *minus)):
          continue
        r, se = claims.contrast([reports.contrast_group(summaries[v], key) for v in plus],
                                [reports.contrast_group(summaries[v], key) for v in minus])
        rows.append({"contrast": label, "difference": r, "standard_error": se,
                     "verdict": judge(drop, drop_se, r, se)})
      if rows:
        found[cause] = {"verdict": _combine([r["verdict"] for r in rows]), "contrasts": rows}
    out[setting] = found
  return out


def recommendation(summaries, s: int) -> list[str]:
  """The variant at the best mean across-sensor accuracy (both settings) against plain S."""
  score = {n: float(np.mean([np.mean([r[f"{st}/across"] for r in runs]) for st in SETTINGS]))
           for n, runs in summaries.items()}
  best, base = max(score, key=score.get), f"plain_{s}"
  if base not in summaries:
    return [f"Highest mean across-sensor accuracy: {best} ({score[best]:.1f}%)."]
  lines = [f"Highest mean across-sensor accuracy (unseen grasps and tools): `{best}` "
           f"({score[best]:.1f}%), against `{base}` ({score[base]:.1f}%), the training "
           "config at the small batch."]
  if best != base:
    words = []
    for setting in SETTINGS:
      key = f"{setting}/across"
      d, se = claims.contrast([reports.contrast_group(summaries[best], key)],
                              [reports.contrast_group(summaries[base], key)])
      words.append(f"{setting.replace('_', ' ')} {d:+.1f} ± {2 * se:.1f} points")
    lines.append(f"Difference (± 2 standard errors): {'; '.join(words)}. A difference within "
                 "its ± is no evidence for leaving it.")
  return lines


COLUMNS = (("unseen_grasps/within", "{:.1f}"), ("unseen_grasps/across", "{:.1f}"),
           ("unseen_tools/within", "{:.1f}"), ("unseen_tools/across", "{:.1f}"),
           ("unseen_grasps/retrieval_R@1", "{:.1f}"), ("unseen_grasps/mixing_z", "{:.2f}"),
           ("unseen_grasps/modality_gap_z", "{:.3f}"))


def question_table(summaries, names: Sequence[str]) -> list[str]:
  lines = ["| variant | batch | negatives / anchor | BN batch | steps | pairs seen | seeds | "
           "grasps within | grasps across | tools within | tools across | R@1 | mixing z "
           "| modality gap |", "|" + "---|" * 14]
  for name in names:
    runs = summaries[name]
    first = runs[0]
    batch = first["pairs_seen"] // first["steps"]
    cells = [reports.cell_text(summaries, name, key, fmt) if key in first else "-"
             for key, fmt in COLUMNS]
    lines.append(f"| {name} | {batch:.0f} | {first['negatives']:.0f} | {first['bn_batch']:.0f} | "
                 f"{first['steps']:.0f} | {first['pairs_seen']:.0f} | {len(runs)} | "
                 + " | ".join(cells) + " |")
  return lines


def verdict_lines(found: Mapping[str, Any]) -> list[str]:
  lines = []
  for setting, per_cause in found.items():
    drop = per_cause["drop"]
    lines.append(f"- **{setting.replace('_', ' ')}**: drop from S to 2S "
                 f"{drop['difference']:+.1f} points (standard error {drop['standard_error']:.1f}).")
    for cause, result in per_cause.items():
      if cause == "drop":
        continue
      detail = "; ".join(f"{c['contrast']}: {c['difference']:+.1f} (se {c['standard_error']:.1f})"
                         for c in result["contrasts"])
      lines.append(f"  - {cause}: **{result['verdict']}** ({detail}).")
  return lines


def markdown_report(summaries, questions, found, meta: Mapping[str, Any],
                    figures: Mapping[str, str]) -> str:
  s = meta["small"]
  lines = [f"# Negatives ablation ({meta['preset']} preset)", "",
           *([common.provenance_markdown(meta["provenance"]), ""] if "provenance" in meta else []),
           f"Command: `{meta['command']}`. Dataset `{meta['dataset']}` ({meta['source']} data); "
           f"training config `{meta['train_config']}`; {meta['epochs']:g} epochs per run unless "
           f"the variant says otherwise; seeds {meta['seeds']} for the first two questions, "
           f"{meta['few_seeds']} for the others. Wall time {meta['wall_s'] / 60:.0f} min.", "",
           "Each accuracy cell: mean ± standard deviation over seeds [95% interval of the mean, "
           "from the seed spread and a bootstrap over test grasps]; with one seed the interval is "
           "the bootstrap's alone, so it says nothing of training noise.", ""]
  if meta.get("not_run"):
    lines += [f"Not run (left out of every table, plot and verdict): "
              f"{', '.join(meta['not_run'])}.", ""]
  for q, title, names in questions:
    lines += [f"## {title}", ""] + question_table(summaries, names) + [
        "", f"![{title}]({figures[title]})", ""]
  lines += ["## Verdicts (across-sensor accuracy)", "",
            f"S = {s}. A cause is *supported* when setting it back to its value at S recovers "
            "accuracy beyond twice the standard error, *ruled out* when a drop is detected and "
            "even the top of that interval is below half of it, and otherwise *not resolved at "
            "this noise level*. The questions with one seed resolve only differences larger than "
            "the bootstrap's interval and the (unmeasured) seed spread.", ""]
  lines += verdict_lines(found) or ["- (the plain S and 2S runs are needed for any verdict)"]
  lines += ["", "## Recommendation", ""] + [f"- {line}" for line in recommendation(summaries, s)]
  lines.append("")
  return "\n".join(lines)
