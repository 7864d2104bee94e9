r"""The scaling study: where CTTP converges on a CPU, with its upper bounds.

  cttp-scaling --preset cpu --workdir runs/scaling     # docs/reports/scaling/report.md
  cttp-scaling --preset tiny --workdir /tmp/scaling    # the same code in seconds

Each variant of the preset (experiments/scaling/config.py) trains one run with
learning curves on validation grasps (config.train_evals), is evaluated on the
test splits, and gives one row of WORKDIR/scaling_report.md: the setting, the
compute (pairs seen, steps, training and curve-evaluation seconds), the linear
probe's within/across accuracy on unseen grasps with its grasp-bootstrap
interval and per direction, retrieval, sensor mixing, and whether each curve
has flattened. WORKDIR/scaling_curves.png overlays the curves. Datasets are built
once into --data-root (default WORKDIR/data/<config>); runs resume, and a
finished run is not retrained.
"""

from __future__ import annotations

import os
import time
from typing import Any, Mapping, Sequence

import numpy as np

from cttp_jax import losses
from cttp_jax.evaluation import encoders
from cttp_jax.evaluation import evaluate
from cttp_jax.evaluation import plots
from cttp_jax.evaluation import registry
from cttp_jax.rundir import metrics_writer
from cttp_jax.training import config_checks
from experiments import common

DIRECTIONS = common.PAPER_DIRECTIONS


def curve(metrics: Sequence[Mapping[str, float]], key: str) -> tuple[np.ndarray, np.ndarray]:
  """(steps, values) of the learning-curve figure `key` (logged as eval/<key>)."""
  points = [(m["step"], m[f"eval/{key}"]) for m in metrics if f"eval/{key}" in m]
  steps, values = zip(*points) if points else ((), ())
  return np.asarray(steps, float), np.asarray(values, float)


def training_seconds(metrics: Sequence[Mapping[str, float]], batch_size: int) -> float:
  """Seconds spent in training steps, from each log window's steps and pairs/s
  (compilation and evaluation excluded, as the loop times them)."""
  total, previous = 0.0, 0
  for m in metrics:
    if m.get("pairs_per_s"):
      total += (m["step"] - previous) * batch_size / m["pairs_per_s"]
    previous = m["step"]
  return float(total)


def has_flattened(values: np.ndarray) -> bool | None:
  """Whether the last quarter of a curve's points has the mean of the quarter
  before, within twice the standard error of the difference (their spread
  estimates the noise); None with fewer than 8 points."""
  if len(values) < 8:
    return None
  q = len(values) // 4
  last, before = values[-q:], values[-2 * q:-q]
  se = np.sqrt(np.var(last, ddof=1) / q + np.var(before, ddof=1) / q)
  return bool(abs(last.mean() - before.mean()) <= 2 * max(se, 1e-9))


def run_row(name: str, spec: str, config, run_dir: str, results: Mapping[str, Any],
            num_train: int, curve_keys: Sequence[str]) -> dict[str, Any]:
  """One variant's figures: setting, compute, test accuracies, curve convergence."""
  metrics = metrics_writer.read_metrics(run_dir)
  probe = results["classification"]["unseen_grasps"]
  summary = registry.summarise(results)
  row = {"name": name, "config": spec, "train_pairs": num_train,
         "image_size": config.data.image_size, "width": config.model.encoder.width,
         "epochs": config.train.num_epochs, "learning_rate": config.optim.learning_rate,
         "objective": config.loss.name, "steps": config_checks.total_steps(config, num_train),
         "pairs_seen": config_checks.total_steps(config, num_train) * config.train.global_batch_size,
         "train_s": training_seconds(metrics, config.train.global_batch_size),
         "curve_eval_s": float(sum(m.get("eval_s", 0.0) for m in metrics)),
         **_probe_figures(probe), **_partner_figures(summary), "retrieval_R@1": summary.get("unseen_grasps/retrieval_R@1"),
         "mixing_z": summary.get("unseen_grasps/mixing_z")}
  if config.loss.name == losses.SUPERVISED:
    row["objective"] = f"supervised ({'+'.join(config.loss.sensors)})"
  row["flattened"] = {key: has_flattened(curve(metrics, key)[1]) for key in curve_keys}
  return row


RAW_PIXELS = "raw_pixels"  # Spec "raw_pixels:<training config>": its image size and evals.


def raw_pixels_row(name: str, spec: str, ds, run_dir: str, evals: Sequence[str]) -> dict[str, Any]:
  """The row of a linear probe (and kNN, ...) on the flattened preprocessed frames,
  at the image size and with the evaluator settings of the training config in `spec`."""
  config = common.training_config(spec.partition(":")[2] or "reference")
  encoder = encoders.raw_pixels(config.data.image_size)
  out = os.path.join(run_dir, "eval")
  results = next(iter(evaluate.evaluate_bn_modes(
      encoder, ds, out, registry.select(config.evals, evals), (), name="raw pixels",
      batch_size=config.eval_batch_size).values()))
  probe = results["classification"]["unseen_grasps"]
  summary = registry.summarise(results)
  return {"name": name, "config": spec, "train_pairs": ds.num_examples("train"),
          "image_size": config.data.image_size, "width": 0, "epochs": 0, "learning_rate": 0.0,
          "objective": "none (raw pixels)", "steps": 0, "pairs_seen": 0, "train_s": 0.0,
          "curve_eval_s": 0.0, **_probe_figures(probe), **_partner_figures(summary),
          "retrieval_R@1": summary.get("unseen_grasps/retrieval_R@1"),
          "mixing_z": summary.get("unseen_grasps/mixing_z"), "flattened": {}}


def _probe_figures(probe: Mapping[str, Any]) -> dict[str, Any]:
  """Percent within/across with their intervals and every direction, of one setting."""
  return {"within": 100 * probe["within"], "within_ci95": [100 * x for x in probe["within_ci95"]],
          "across": 100 * probe["across"], "across_ci95": [100 * x for x in probe["across_ci95"]],
          **{d: 100 * probe[d]["accuracy"] for d in DIRECTIONS}}


def _partner_figures(summary: Mapping[str, float]) -> dict[str, float | None]:
  """Shares (%) of nearest other-sensor neighbours of the same tool / a near pose of another."""
  return {k: summary.get(f"partners/{k}") for k in ("same_tool", "near_pose_other_tool")}


def plot_curves(curves: Mapping[str, Mapping[str, tuple]], path: str) -> str:
  """One panel per curve figure, a line per variant, against pairs seen; the first
  variant (the reference) widest, since others may retrace it."""
  panels = {}
  for i, (name, per_key) in enumerate(curves.items()):
    style = {"linestyle": "--" if name.startswith("supervised") else "-",
             "linewidth": 3.0 if i == 0 else 1.2, "alpha": 0.6 if i == 0 else 1.0}
    for key, (pairs, values) in per_key.items():
      lines = panels.setdefault(f"{key} (validation grasps)", [])
      if len(values):
        lines.append((name, pairs / 1000, values, None, style))
  return plots.curve_panels(panels, path, "CTTP scaling study: learning curves (kNN on h, "
                            "retrieval and mixing on z)")


def _flat_word(value) -> str:
  return {True: "yes", False: "no", None: "-"}[value]


def _num(value, fmt: str = "{:.1f}") -> str:
  return "-" if value is None else fmt.format(value)


def markdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
  head = ("| variant | objective | train pairs | px | width | epochs | lr | steps | pairs seen "
          "| train s | curve eval s | within [95% CI] | across [95% CI] | "
          + " | ".join(DIRECTIONS) + " | R@1 | mixing z | NN same tool | NN near pose, other tool "
          "| curves flat (kNN w/a, R@1, mixing) |")
  lines = [head, "|" + "---|" * (head.count("|") - 1)]
  for r in rows:
    ci = lambda k: f"{r[k]:.1f} [{r[k + '_ci95'][0]:.1f}, {r[k + '_ci95'][1]:.1f}]"
    flat = ", ".join(_flat_word(v) for v in r["flattened"].values()) or "-"
    lines.append(
        f"| {r['name']} | {r['objective']} | {r['train_pairs']} | {r['image_size']} | {r['width']} "
        f"| {r['epochs']} | {r['learning_rate']:g} | {r['steps']} | {r['pairs_seen']} "
        f"| {r['train_s']:.0f} | {r['curve_eval_s']:.0f} | {ci('within')} | {ci('across')} | "
        + " | ".join(f"{r[d]:.1f}" for d in DIRECTIONS)
        + f" | {_num(r['retrieval_R@1'])} | {_num(r['mixing_z'], '{:.2f}')} "
        f"| {_num(r['same_tool'])} | {_num(r['near_pose_other_tool'])} | {flat} |")
  return "\n".join(lines)


def main(argv=None) -> None:
  parser = common.make_parser("cttp-scaling", __doc__, ("cpu", "tiny"), "cpu")
  parser.set_defaults(preset="cpu")
  parser.add_argument("--data-root", help="where each dataset config is built "
                      "(default WORKDIR/data): <root>/<config>/synthetic_touch/...")
  parser.add_argument("--only", help="comma-separated variant names to run (default: all)")
  args = parser.parse_args(argv)
  if args.data_dir:
    parser.error("--data-dir: the study builds its datasets; use --data-root")
  study = common.load_preset("scaling", args.preset, "cttp-scaling")
  workdir = os.path.abspath(args.workdir)
  data_root = os.path.abspath(args.data_root or os.path.join(workdir, "data"))
  only = set(args.only.split(",")) if args.only else None
  start, started = time.perf_counter(), time.time()
  rows, curves = [], {}
  for name, dataset, spec in study.variants:
    if only and name not in only:
      continue
    ds = common.ensure_dataset(None, workdir, dataset, build_dir=os.path.join(data_root, dataset))
    num_train = ds.num_examples("train")
    run_dir = os.path.join(workdir, "runs", name)
    if spec.startswith(RAW_PIXELS):  # The floor: nothing to train.
      rows.append(raw_pixels_row(name, spec, ds, run_dir, study.evals))
      continue
    config = common.training_config(spec, ds.directory)
    config.train_evals.names = tuple(study.curve_evals)
    common.train_run(config, run_dir, args.reuse_stale)
    results = next(iter(common.evaluate_run(run_dir, ds, config, evals=study.evals).values()))
    rows.append(run_row(name, spec, config, run_dir, results, num_train, study.curve_metrics))
    metrics = metrics_writer.read_metrics(run_dir)
    per_key = {}
    for key in study.curve_metrics:
      steps, values = curve(metrics, key)
      per_key[key] = (steps * config.train.global_batch_size, values)
    curves[name] = per_key
    r = rows[-1]
    print(f"[scaling] {name}: within {r['within']:.1f} across {r['across']:.1f} "
          f"({time.perf_counter() - start:.0f} s)", flush=True)
  plot = plot_curves(curves, os.path.join(workdir, "scaling_curves.png"))
  head = common.report_provenance(
      [os.path.join(workdir, "runs", name) for name, _, spec in study.variants
       if (not only or name in only) and not spec.startswith(RAW_PIXELS)], started)
  common.write_results(workdir, "scaling", "scaling", start,
                       {"provenance": head, "preset": study.preset, "rows": rows},
                       lambda: f"# Scaling study ({study.preset})\n\n"
                               f"{common.provenance_markdown(head)}\n\n{markdown_table(rows)}\n\n"
                               f"![curves]({os.path.basename(plot)})\n")


def run() -> None:
  """cttp-scaling: the console entry; the runtime first (cttp_jax/runtime.py)."""
  common.console_entry("cttp-scaling", main)


if __name__ == "__main__":
  run()
