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

import jax
from flax import serialization
import numpy as np

import ml_collections

from cttp_jax import inference
from cttp_jax import t3_pretrain
from cttp_jax.configs import demo as demo_config
from cttp_jax.configs import loader
from cttp_jax.data import pipeline
from cttp_jax import io_util
from cttp_jax.evaluation import encoders
from cttp_jax.evaluation import evaluate
from cttp_jax.evaluation import plots
from cttp_jax.evaluation import registry
from cttp_jax.evaluation import tables
from cttp_jax.evaluation import tsne
from cttp_jax.models import t3 as t3_lib
from experiments import common

MODES = {"T3 PT": "mae", "T3 Class PT": "class", "T3 Pose PT": "pose"}
NOT_FOR_CLASSIFICATION = ("T3 Class PT",)
NOT_FOR_POSE = ("T3 Pose PT",)


def _save_params(path: str, params) -> None:
  os.makedirs(os.path.dirname(path), exist_ok=True)
  tmp = path + ".tmp"
  with open(tmp, "wb") as f:
    f.write(serialization.msgpack_serialize(params))
  os.replace(tmp, path)


def _load_params(path: str):
  with open(path, "rb") as f:
    return serialization.msgpack_restore(f.read())


def t3_model_config(spec: str) -> dict:
  """The T3 settings of `spec` ("size=demo|tiny|paper[,image_size=N]").

  Stands in for cttp_jax/configs/t3.py's get_config(spec) until that file exists.
  """
  arg = loader.parse_arg(spec, size="demo", image_size=0)
  if arg.size == "demo":  # A small T3 for CPU, at the demo config's image size.
    cfg = dict(patch_size=8, embed_dim=64, num_heads=4, encoder_depth=1, trunk_depth=3,
               mlp_ratio=4.0, image_size=demo_config.get_config().data.image_size,
               mask_ratio=0.4, decoder_dim=64, decoder_depth=2, decoder_heads=4)
  elif arg.size == "tiny":
    cfg = t3_lib.t3_tiny_config()
  elif arg.size == "paper":
    cfg = t3_lib.t3_paper_config()
  else:
    raise loader.ConfigError(f"T3 config {spec!r}: size must be demo, tiny or paper")
  return dict(cfg, image_size=arg.image_size) if arg.image_size else cfg


def pretrained_t3(preset: ml_collections.ConfigDict, ds, mode: str, workdir: str, seed: int):
  """T3 backbone params for `mode`, pretrained once and kept in workdir."""
  path = os.path.join(workdir, f"t3_{mode}", "params.msgpack")
  if os.path.exists(path):
    return _load_params(path)
  cfg = t3_model_config(preset.t3)
  input_config = pipeline.InputConfig(image_size=cfg["image_size"],
                                      global_batch_size=preset.t3_batch_size, seed=seed)
  batches = iter(pipeline.train_dataset(ds, "train", input_config))
  labels = pipeline.preprocessed_split(ds, "train", cfg["image_size"])
  poses = np.stack([labels[i]["pose"] for i in range(len(labels))])
  pose_mean, pose_std = t3_pretrain.pose_statistics(poses)
  params = t3_pretrain.pretrain_t3(
      cfg, mode, batches, preset.t3_steps, seed=jax.random.key(seed, impl="rbg"),
      num_classes=len(ds.tool_names), pose_mean=pose_mean, pose_std=pose_std)
  _save_params(path, jax.device_get(params["backbone"]))
  return _load_params(path)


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
    params = pretrained_t3(preset, ds, mode, workdir, seed)
    methods[label] = encoders.t3(params, t3_model_config(preset.t3), mode,
                                 {"steps": preset.t3_steps, "seed": seed,
                                  "batch_size": preset.t3_batch_size})
    print(f"[baselines] {label} ready ({time.perf_counter() - start:.0f} s)", flush=True)

  results, panels = {}, []
  evals = registry.select(config.evals, exclude=("tsne",))  # One t-SNE grid for all.
  for label, encoder in methods.items():
    out = os.path.join(workdir, "eval", label.lower().replace(" ", "_"))
    results[label] = evaluate.evaluate_encoder(encoder, ds, out, evals, name=label,
                                               batch_size=config.eval_batch_size)
    panels.append(common.tsne_panel(label, out))
    print(f"[baselines] {label}: {evaluate.summary_line(results[label])} "
          f"({time.perf_counter() - start:.0f} s)", flush=True)

  classification = {m: r["classification"] for m, r in results.items()
                    if m not in NOT_FOR_CLASSIFICATION}
  pose = {m: r["pose"] for m, r in results.items() if m not in NOT_FOR_POSE}
  written = tables.all_tables(classification, pose, paper=True)
  for name, text in written.items():
    with open(os.path.join(workdir, f"baselines_{name}"), "w") as f:
      f.write(text)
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
  with open(os.path.join(workdir, "baselines_report.md"), "w") as f:
    f.write("\n".join(report) + "\n")
  print(f"[baselines] wrote {workdir}/baselines_report.md in {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
  main(sys.argv[1:])
