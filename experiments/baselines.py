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
experiments/configs/baselines.py.
"""

from __future__ import annotations

import os
import sys
import time

import ml_collections

from cttp_jax import inference
from cttp_jax import t3_train
from cttp_jax import io_util
from cttp_jax.configs import loader
from cttp_jax.evaluation import encoders
from cttp_jax.evaluation import evaluate
from cttp_jax.evaluation import plots
from cttp_jax.evaluation import registry
from cttp_jax.evaluation import tables
from cttp_jax.evaluation import tsne
from experiments import common

MODES = {"T3 PT": "mae", "T3 Class PT": "class", "T3 Pose PT": "pose"}
NOT_FOR_CLASSIFICATION = ("T3 Class PT",)
NOT_FOR_POSE = ("T3 Pose PT",)


def pretrained_t3(preset: ml_collections.ConfigDict, ds, mode: str, workdir: str,
                  seed: int) -> encoders.JaxEncoder:
  """The T3 encoder pretrained in `mode`, from run WORKDIR/t3_<mode> (trained
  once; an interrupted run resumes, a finished one is only loaded)."""
  config = loader.load_config(
      f"{loader.config_path('t3')}:{preset.t3},mode={mode},seed={seed}")
  config.data.dir = ds.directory
  config.pretraining.num_classes = len(ds.tool_names)
  run_dir = os.path.join(workdir, f"t3_{mode}")
  t3_train.train(config, run_dir)
  params, config, step = t3_train.load_backbone(run_dir)
  model_config = dict(config.model.to_dict(), image_size=config.data.image_size)
  return encoders.t3(params, model_config, mode, {"steps": step, "seed": seed,
                                                  "batch_size": config.train.global_batch_size})


def main(argv=None) -> None:
  parser = common.make_parser("cttp-baselines", __doc__)
  parser.add_argument("--cttp-run", help="an existing cttp-train run to evaluate as CTTP")
  parser.add_argument("--imagenet-weights", help="a cttp-convert-weights output directory")
  args = parser.parse_args(argv)
  preset = common.load_preset("baselines", args.preset, "cttp-baselines")

  start = time.perf_counter()
  workdir = os.path.abspath(args.workdir)
  os.makedirs(workdir, exist_ok=True)
  ds = common.ensure_dataset(args.data_dir, workdir, preset.dataset)
  seed = preset.seed
  config = common.training_config(preset.train_config, [f"data.dir={ds.directory}"], seed=seed)

  cttp_run = args.cttp_run or os.path.join(workdir, "cttp")
  if not args.cttp_run:
    common.train_run(config, cttp_run)
  methods = {"CTTP": inference.load_run(cttp_run),
             "ResNet RI": encoders.random_init(config, seed)}
  skipped = {}
  if args.imagenet_weights:
    methods["ImageNet PT"] = encoders.imagenet(args.imagenet_weights, config.data.image_size)
  else:
    skipped["ImageNet PT"] = ("not run: no converted ImageNet weights were given "
                              "(--imagenet-weights; see docs/baselines.md)")
  for label, mode in MODES.items():
    methods[label] = pretrained_t3(preset, ds, mode, workdir, seed)
    print(f"[baselines] {label} ready ({time.perf_counter() - start:.0f} s)", flush=True)

  results, panels = {}, []
  evals = registry.select(config.evals, exclude=("tsne",))  # One t-SNE grid for all.
  for label, encoder in methods.items():
    out = os.path.join(workdir, "eval", label.lower().replace(" ", "_"))
    modes = preset.cttp_bn_modes if label == "CTTP" else preset.baseline_bn_modes
    variants = evaluate.evaluate_bn_modes(encoder, ds, out, evals, modes, name=label,
                                          batch_size=config.eval_batch_size)
    results.update(variants)
    panels.append(common.tsne_panel(label, out))  # The method's own statistics.
    for key, r in variants.items():
      print(f"[baselines] {key}: {evaluate.summary_line(r)} "
            f"({time.perf_counter() - start:.0f} s)", flush=True)

  classification = {m: evaluate.for_table(r, "classification") for m, r in results.items()
                    if r["method"] not in NOT_FOR_CLASSIFICATION}
  pose = {m: evaluate.for_table(r, "pose") for m, r in results.items()
          if r["method"] not in NOT_FOR_POSE}
  written = tables.all_tables(classification, pose, paper=True)
  for name, text in written.items():
    io_util.write_text_atomic(os.path.join(workdir, f"baselines_{name}"), text)
  series = {m: {k: (v, 0.0, 1) for k, v in registry.summarise(results[m]).items()}
            for m in classification}
  figure = plots.grouped_accuracy_bars(
      series, os.path.join(workdir, "baselines_classification.png"),
      f"CTTP vs baselines ({ds.metadata.get('source', 'real')} data, {preset.preset} preset)")
  grid = tsne.tsne_grid(panels, os.path.join(workdir, "baselines_tsne.png"), key="h",
                        tool_names=ds.tool_names, max_points=400, max_iter=750)
  io_util.write_json_atomic(os.path.join(workdir, "baselines_results.json"),
                              {"results": results, "skipped": skipped})
  source = ds.metadata.get("source", "real")
  report = [f"# CTTP vs baselines ({preset.preset} preset, {source} data)", "",
            f"All numbers below are measured on **{source}** data "
            f"(`{ds.directory}`) unless a row is marked (paper).", "",
            "## Tool classification (linear probe on h, top-1 %)", "",
            "Each cell: accuracy [95% bootstrap interval over test grasps]. BN statistics: "
            "per_sensor = one set per sensor kept in training (CTTP's default; test-time "
            "adaptation), shared = one set for both sensors (the paper's setting: one torch "
            "encoder), recalibrated = recomputed per sensor on unlabelled train frames (any "
            "BatchNorm encoder; needs frames of the target sensor), none = no BatchNorm (T3).", "",
            written["classification.md"], "",
            f"![comparison]({os.path.basename(figure)})", "",
            "## In-hand pose, unseen grasps", "", written.get("pose_unseen_grasps.md", ""), "",
            "## In-hand pose, unseen tools", "", written.get("pose_unseen_tools.md", ""), "",
            "## Offline insertion proxy (Bubble-trained heads on GelSlim, unseen tools)", ""]
  for m, r in results.items():
    ins = r["insertion_proxy"]
    report.append(f"- {m}: {ins['successes']}/{ins['num_trials']}")
  report.append(f"\n({next(iter(results.values()))['insertion_proxy']['note']})")
  report += ["", f"![t-SNE per method]({os.path.basename(grid)})", "",
             "Fairness rule: T3 Class PT is shown only for pose and T3 Pose PT only for "
             "classification (each on the task it was not pretrained on)."]
  for m, why in skipped.items():
    report.append(f"- {m}: {why}.")
  io_util.write_text_atomic(os.path.join(workdir, "baselines_report.md"), "\n".join(report) + "\n")
  print(f"[baselines] wrote {workdir}/baselines_report.md in {time.perf_counter() - start:.0f} s")


def run() -> None:
  """cttp-baselines: the console entry; the runtime first (cttp_jax/runtime.py)."""
  from cttp_jax import runtime  # pylint: disable=g-import-not-at-top
  runtime.setup()
  main(sys.argv[1:])


if __name__ == "__main__":
  main(sys.argv[1:])
