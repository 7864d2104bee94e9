r"""CTTP against the paper's baselines, through one evaluation pipeline.

  cttp-baselines --preset demo --workdir runs/baselines            # CPU
  cttp-baselines --preset paper --data-dir DATA --workdir runs/baselines_paper \
      --imagenet-weights converted/resnet50_torchvision                # GPU

Methods: CTTP (trained here, or --cttp-run), ResNet RI (the CTTP architecture
untrained), ImageNet PT (a converted ResNet-50, only with --imagenet-weights:
nothing downloads weights here), T3 PT (MAE), T3 Class PT, T3 Pose PT.
The paper's fairness rule is kept: T3 Class PT appears only in the pose
tables and T3 Pose PT only in the classification chart, so each is judged on
the task it was not pretrained on. Writes WORKDIR/baselines_report.md,
baselines_results.json, baselines_classification.png, tables and a t-SNE grid.
Every step is resumable. The presets (dataset, training config, T3 settings) are
experiments/baselines/config.py.
"""

from __future__ import annotations

import os
import time

from typing import Mapping

import ml_collections
import numpy as np

from cttp_jax import inference
from cttp_jax.configs import loader
from cttp_jax.evaluation import encoders
from cttp_jax.evaluation import evaluate
from cttp_jax.evaluation import plots
from cttp_jax.evaluation import registry
from cttp_jax.evaluation import tables
from cttp_jax.evaluation import tsne
from cttp_jax.rundir import io_util
from cttp_jax.training import t3
from data_prep import sensors as sensors_lib
from experiments import claims
from experiments import common

MODES = {"T3 PT": "mae", "T3 Class PT": "class", "T3 Pose PT": "pose"}
NOT_FOR_CLASSIFICATION = ("T3 Class PT",)
NOT_FOR_POSE = ("T3 Pose PT",)


def pretrained_t3(preset: ml_collections.ConfigDict, ds, mode: str, workdir: str,
                  seed: int) -> encoders.JaxEncoder:
  """The T3 encoder pretrained in `mode`, from run `workdir`/t3_<mode> (trained
  once; an interrupted run resumes, a finished one is only loaded)."""
  config = loader.load_config(
      f"{loader.config_path('t3')}:{preset.t3},mode={mode},seed={seed}")
  config.data.dir = ds.directory
  config.pretraining.num_classes = len(ds.tool_names)
  run_dir = os.path.join(workdir, f"t3_{mode}")
  common.train_run(config, run_dir, preset.get("reuse_stale", False), trainer=t3.train)
  params, config, step = t3.load_backbone(run_dir)
  model_config = dict(config.model.to_dict(), image_size=config.data.image_size)
  return encoders.t3(params, model_config, mode, {"steps": step, "seed": seed,
                                                  "batch_size": config.train.global_batch_size})


def seed_methods(preset, ds, config, workdir: str, seed: int, cttp_run: str | None,
                 imagenet_weights: str | None) -> tuple[dict, dict]:
  """The methods of one seed ({label: encoder}) and those skipped ({label: why});
  every run of seed s lives in WORKDIR/seed<s>/."""
  seed_dir = os.path.join(workdir, f"seed{seed}")
  if not cttp_run:
    cttp_run = os.path.join(seed_dir, "cttp")
    common.train_run(config, cttp_run, preset.get("reuse_stale", False))
  methods = {"CTTP": inference.load_run(cttp_run),
             "ResNet RI": encoders.random_init(config, seed)}
  skipped = {}
  if imagenet_weights:
    methods["ImageNet PT"] = encoders.imagenet(imagenet_weights, config.data.image_size)
  else:
    skipped["ImageNet PT"] = ("not run: no converted ImageNet weights were given "
                              "(--imagenet-weights; see docs/reports/baselines/report.md)")
  for label, mode in MODES.items():
    methods[label] = pretrained_t3(preset, ds, mode, seed_dir, seed)
  return methods, skipped


def evaluate_methods(methods: dict, ds, config, preset, seed_dir: str, start: float
                     ) -> tuple[dict, list]:
  """({variant: results} under each method's BatchNorm statistics modes, t-SNE panels)."""
  results, panels = {}, []
  evals = registry.select(config.evals, exclude=("tsne",))  # One t-SNE grid for all.
  for label, encoder in methods.items():
    out = os.path.join(seed_dir, "eval", label.lower().replace(" ", "_"))
    modes = preset.cttp_bn_modes if label == "CTTP" else preset.baseline_bn_modes
    variants = evaluate.evaluate_bn_modes(encoder, ds, out, evals, modes, name=label,
                                          batch_size=config.eval_batch_size)
    results.update(variants)
    panels.append(common.tsne_panel(label, out))  # The method's own statistics.
    for key, r in variants.items():
      print(f"[baselines] {key} ({os.path.basename(seed_dir)}): {evaluate.summary_line(r)} "
            f"({time.perf_counter() - start:.0f} s)", flush=True)
  return results, panels


def _mean_and_interval(values, intervals, bounds=(-np.inf, np.inf)):
  """(mean, 95% interval of the mean) over seeds: claims.mean_interval of the values with
  each seed's bootstrap half-width, clipped to `bounds` (an accuracy's [0, 1])."""
  halfwidths = [(high - low) / 2 for low, high in intervals]
  low, high = claims.mean_interval(values, halfwidths)
  return float(np.mean(values)), [float(max(low, bounds[0])), float(min(high, bounds[1]))]


def seed_mean_classification(runs: list[Mapping]) -> dict:
  """The classification results of several seeds as one table entry: within/across are
  means over seeds with the 95% interval of the mean (seed spread and bootstrap)."""
  out = {k: runs[0][k] for k in ("method", "bn_stats") if k in runs[0]}
  for setting in tables.SETTINGS:
    parts = [r[setting] for r in runs]
    entry = {"chance_uniform": parts[0]["chance_uniform"], "seeds": len(runs)}
    for kind in ("within", "across"):
      entry[kind], entry[f"{kind}_ci95"] = _mean_and_interval(
          [p[kind] for p in parts], [p[f"{kind}_ci95"] for p in parts], bounds=(0.0, 1.0))
      entry[f"{kind}_per_seed"] = [p[kind] for p in parts]
    out[setting] = entry
  return out


def seed_mean_pose(runs: list[Mapping]) -> dict:
  """Pose results of several seeds: each axis' mean and std averaged over seeds, with the
  95% interval of the mean error (seed spread and bootstrap)."""
  out = {k: runs[0][k] for k in ("method", "bn_stats") if k in runs[0]}
  for setting in tables.SETTINGS:
    out[setting] = {}
    for section in ("within", "across"):
      parts = [r[setting][section] for r in runs]
      entry = {"ci95": {}}
      for axis in tables.POSE_AXES:
        mean, ci = _mean_and_interval([p[axis]["mean"] for p in parts],
                                      [p["ci95"][axis]["mean"] for p in parts])
        entry[axis] = {"mean": mean, "std": float(np.mean([p[axis]["std"] for p in parts]))}
        entry["ci95"][axis] = {"mean": ci}
      for share in ("theta_within_5", "theta_within_10"):
        entry[share] = float(np.mean([p[share] for p in parts]))
      out[setting][section] = entry
  return out


def main(argv=None) -> None:
  parser = common.make_parser("cttp-baselines", __doc__, ("demo", "tiny", "paper", "reference"))
  parser.add_argument("--cttp-run", help="an existing cttp-train run to evaluate as CTTP "
                      "(then one seed, the preset's first)")
  parser.add_argument("--imagenet-weights", help="a cttp-convert-weights output directory")
  args = parser.parse_args(argv)
  preset = common.load_preset("baselines", args.preset, "cttp-baselines")
  preset.reuse_stale = args.reuse_stale

  start, started, workdir, ds = common.open_study(args.workdir, args.data_dir, preset.dataset)
  seeds = preset.seeds[:1] if args.cttp_run else preset.seeds
  per_seed, panels = {}, []
  for seed in seeds:
    config = common.training_config(preset.train_config, ds.directory, seed=seed)
    methods, skipped = seed_methods(preset, ds, config, workdir, seed, args.cttp_run,
                                    args.imagenet_weights)
    per_seed[seed], seed_panels = evaluate_methods(methods, ds, config, preset,
                                                   os.path.join(workdir, f"seed{seed}"), start)
    panels = panels or seed_panels  # The t-SNE grid shows the first seed.
  head = common.report_provenance(
      [os.path.join(workdir, f"seed{seed}", name) for seed in seeds
       for name in ("cttp", *(f"t3_{mode}" for mode in MODES.values()))], started, ds)
  write_outputs(workdir, ds, preset, per_seed, panels, skipped, head)
  print(f"[baselines] wrote {workdir}/baselines_report.md in {time.perf_counter() - start:.0f} s")


def write_outputs(workdir: str, ds, preset, per_seed: Mapping[int, Mapping], panels, skipped,
                  head: Mapping | None = None) -> None:
  """Tables (means over seeds with intervals), the bar chart, t-SNE grid, JSON and report."""
  runs = list(per_seed.values())
  variants = list(runs[0])
  classification = {v: seed_mean_classification([evaluate.for_table(r[v], "classification")
                                                  for r in runs])
                    for v in variants if runs[0][v]["method"] not in NOT_FOR_CLASSIFICATION}
  pose = {v: seed_mean_pose([evaluate.for_table(r[v], "pose") for r in runs])
          for v in variants if runs[0][v]["method"] not in NOT_FOR_POSE}
  written = tables.all_tables(classification, pose, paper=True)
  for name, text in written.items():
    io_util.write_text_atomic(os.path.join(workdir, f"baselines_{name}"), text)
  sweep_like = {v: [registry.summarise(r[v]) for r in runs] for v in classification}
  series = {v: {k: (float(np.mean([s[k] for s in seeds])), float(np.std([s[k] for s in seeds])),
                    len(seeds)) for k in seeds[0]} for v, seeds in sweep_like.items()}
  source = ds.metadata.get("source", "real")
  figure = plots.grouped_accuracy_bars(
      series, os.path.join(workdir, "baselines_classification.png"),
      f"CTTP vs baselines ({source} data, {preset.preset} preset, {len(runs)} seed(s))")
  grid = tsne.tsne_grid(panels, os.path.join(workdir, "baselines_tsne.png"), key="h",
                        tool_names=ds.tool_names, max_points=400, max_iter=750)
  io_util.write_json_atomic(os.path.join(workdir, "baselines_results.json"),
                            {"provenance": dict(head or {}),
                             "per_seed": {str(s): r for s, r in per_seed.items()},
                             "mean_over_seeds": {"classification": classification, "pose": pose},
                             "skipped": skipped})
  report = _report(ds, preset, per_seed, written, figure, grid, skipped, head)
  io_util.write_text_atomic(os.path.join(workdir, "baselines_report.md"), report)


def _report(ds, preset, per_seed, written, figure, grid, skipped, head=None) -> str:
  source = ds.metadata.get("source", "real")
  seeds = ", ".join(str(s) for s in per_seed)
  # The insertion proxy's heads train on the paper's first sensor, run on its second.
  trained, run_on = (sensors_lib.get(s).short_title for s in sensors_lib.TOUCH2TOUCH)
  lines = [f"# CTTP vs baselines ({preset.preset} preset, {source} data)", "",
           *([common.provenance_markdown(head), ""] if head else []),
           f"All numbers below are measured on **{source}** data (`{ds.directory}`) unless a "
           f"row is marked (paper): the mean over seeds {seeds}.", "",
           "## Tool classification (linear probe on h, top-1 %)", "",
           "Each cell: mean over seeds [95% interval of the mean, from the seed spread and a "
           "bootstrap over test grasps]. BN statistics: per_sensor = one set per sensor kept in "
           "training (CTTP's default; test-time adaptation), shared = one set for both sensors "
           "(the paper's setting: one torch encoder), recalibrated = recomputed per sensor on "
           "unlabelled train frames (any BatchNorm encoder; needs frames of the target sensor), "
           "none = no BatchNorm (T3).", "",
           written["classification.md"], "", f"![comparison]({os.path.basename(figure)})", "",
           "## In-hand pose, unseen grasps", "", written.get("pose_unseen_grasps.md", ""), "",
           "## In-hand pose, unseen tools", "", written.get("pose_unseen_tools.md", ""), "",
           "Pose cells: signed error, mean ± std (averaged over seeds) [95% interval of the mean "
           "error].", "",
           f"## Offline insertion proxy ({trained}-trained heads on {run_on}, unseen tools)", ""]
  first = next(iter(per_seed.values()))
  for variant in first:
    counts = [r[variant]["insertion_proxy"]["successes"] for r in per_seed.values()]
    lines.append(f"- {variant}: {', '.join(str(c) for c in counts)} of "
                 f"{first[variant]['insertion_proxy']['num_trials']} (per seed)")
  lines += [f"\n({next(iter(first.values()))['insertion_proxy']['note']})", "",
            f"![t-SNE per method]({os.path.basename(grid)})", "",
            "Fairness rule: T3 Class PT is shown only for pose and T3 Pose PT only for "
            "classification (each on the task it was not pretrained on)."]
  lines += [f"- {m}: {why}." for m, why in skipped.items()]
  return "\n".join(lines) + "\n"


def run() -> None:
  """cttp-baselines: the console entry; the runtime first (cttp_jax/runtime.py)."""
  common.console_entry("cttp-baselines", main)


if __name__ == "__main__":
  run()
