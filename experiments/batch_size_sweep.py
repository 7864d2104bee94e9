r"""The batch-size sweep, the project's main job.

  cttp-sweep --preset demo --workdir runs/sweep              # CPU, from nothing
  cttp-sweep --preset paper --data-dir DATA --workdir runs/sweep_paper   # GPU

For each batch size (16 ... 256) and seed: train CTTP on the same number of
examples with the same seed, evaluate it (classification within/across
sensors for unseen grasps and tools, retrieval, alignment metrics), then write
WORKDIR/sweep_results.json, WORKDIR/sweep_report.md and the plots:
accuracy bars, the alignment-vs-discrimination chart and a t-SNE grid.
Resumable: finished runs are not retrained; an interrupted one resumes from
its checkpoint. Without --data-dir the preset's simulated dataset is built
into WORKDIR/data first. The demo preset takes about 7 minutes on a quiet
2-core CPU and should reproduce docs/sweep_demo_report.md exactly.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from cttp_jax import io_util
from cttp_jax.evaluation import evaluate
from cttp_jax.evaluation import sweep
from cttp_jax.evaluation import tsne
from experiments import common
from experiments import presets


def _sizes(text: str) -> tuple[int, ...]:
  try:
    sizes = tuple(int(x) for x in text.split(","))
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
  if not sizes or min(sizes) <= 0:
    raise argparse.ArgumentTypeError(f"batch sizes must be positive, got {text!r}")
  return sizes


def run_config(preset: presets.Preset, data_dir: str, batch_size: int, seed: int,
               num_train: int):
  config = preset.training_config()
  config.data.dir = data_dir
  config.seed = seed
  config.train.global_batch_size = batch_size
  config.train.num_epochs = 0
  config.train.num_examples = int(round(preset.train_epochs * num_train))
  # Log and checkpoint at a similar wall-clock rhythm whatever the batch size.
  steps = config.train.num_examples // batch_size
  config.train.log_every_steps = max(1, min(50, steps // 20))
  config.train.checkpoint_every_steps = max(10, steps // 4)
  return config


def main(argv=None) -> None:
  parser = common.make_parser("cttp-sweep", __doc__)
  parser.add_argument("--batch-sizes", type=_sizes, help="e.g. 16,32,64,128,256")
  parser.add_argument("--seeds", type=_sizes, help="e.g. 42,43,44 for error bars")
  args = parser.parse_args(argv)
  preset = common.get_preset(args.preset, "cttp-sweep")

  start = time.perf_counter()
  workdir = os.path.abspath(args.workdir)
  os.makedirs(workdir, exist_ok=True)
  batch_sizes = args.batch_sizes or preset.batch_sizes
  seeds = args.seeds or preset.seeds
  ds = common.ensure_dataset(args.data_dir, workdir, preset.dataset_config)
  num_train = ds.num_examples("train")
  print(f"[sweep] dataset {ds.directory}: {num_train} train pairs "
        f"({time.perf_counter() - start:.0f} s)", flush=True)
  summaries, steps, tsne_panels, run_dirs = {}, {}, [], {}
  for bs in batch_sizes:
    for seed in seeds:
      if num_train < bs:
        raise SystemExit(f"cttp-sweep: error: batch size {bs} exceeds the {num_train} train pairs")
      run_dir = os.path.join(workdir, "runs", f"bs{bs}_seed{seed}")
      config = run_config(preset, ds.directory, bs, seed, num_train)
      common.train_run(config, run_dir)
      results = common.evaluate_run(run_dir, ds)
      summaries.setdefault(bs, []).append(sweep.summarise(results))
      steps[bs] = config.train.num_examples // bs
      run_dirs.setdefault(bs, []).append(run_dir)
      print(f"[sweep] batch {bs} seed {seed}: {evaluate.summary_line(results)} "
            f"({time.perf_counter() - start:.0f} s)", flush=True)
    tsne_panels.append(common.tsne_panel(f"batch {bs}", os.path.join(run_dirs[bs][0], "eval")))

  agg = sweep.aggregate(summaries)
  plots = {
      "Classification accuracy by batch size": sweep.plot_accuracy_bars(
          agg, os.path.join(workdir, "sweep_accuracy.png")),
      "Alignment vs discrimination": sweep.plot_tradeoff(
          agg, os.path.join(workdir, "sweep_tradeoff.png")),
      "t-SNE per batch size (h)": tsne.tsne_grid(
          tsne_panels, os.path.join(workdir, "sweep_tsne.png"), key="h",
          tool_names=ds.tool_names, max_points=400, max_iter=750),
  }
  eval_config = preset.training_config().eval
  meta = {"preset": preset.name, "dataset": ds.directory,
          "source": ds.metadata.get("source", "real"),
          "examples_per_run": int(round(preset.train_epochs * num_train)), "steps": steps,
          "seeds": list(seeds), "batch_sizes": list(batch_sizes),
          "probe": dict(eval_config.probe), "runs": run_dirs}
  io_util.write_json_atomic(os.path.join(workdir, "sweep_results.json"), {
      "meta": meta, "per_run": {str(bs): s for bs, s in summaries.items()},
      "aggregate": {str(bs): {k: list(v) for k, v in m.items()} for bs, m in agg.items()},
      "verdict": sweep.verdict(agg)})
  report = sweep.markdown_report(agg, meta, {t: os.path.basename(p) for t, p in plots.items()})
  with open(os.path.join(workdir, "sweep_report.md"), "w") as f:
    f.write(report)
  print("\n".join(sweep.verdict(agg)))
  print(f"[sweep] wrote {workdir}/sweep_report.md, sweep_results.json and "
        f"{', '.join(os.path.basename(p) for p in plots.values())} in "
        f"{time.perf_counter() - start:.0f} s")


def run() -> None:
  """cttp-sweep: the console entry; the runtime first (cttp_jax/runtime.py)."""
  from cttp_jax import runtime  # pylint: disable=g-import-not-at-top
  runtime.setup()
  main(sys.argv[1:])


if __name__ == "__main__":
  main(sys.argv[1:])
