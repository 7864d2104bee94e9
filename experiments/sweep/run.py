r"""The batch-size sweep, the project's main job.

  cttp-sweep --preset main --workdir runs/main               # the README's main job, CPU
  cttp-sweep --preset demo --workdir runs/sweep              # CPU, the authors' setting, small
  cttp-sweep --preset paper --data-dir DATA --workdir runs/sweep_paper   # GPU

For each batch size (16 ... 256) and seed: train CTTP on the same number of
examples with the same seed, evaluate it (classification within/across
sensors for unseen grasps and tools, retrieval, alignment metrics), then write
WORKDIR/sweep_results.json, WORKDIR/sweep_report.md and the plots:
accuracy bars, the alignment-vs-discrimination chart and a t-SNE grid.
Resumable: finished runs are not retrained; an interrupted one resumes from
its checkpoint. Without --data-dir the preset's simulated dataset is built
into WORKDIR/data first. The main preset took 33 min 9 s on a quiet 2-core AMD EPYC
(2026-12-23, peak 3.5 GB; docs/reports/main/report.md, whose batch-128 figures an earlier
run in a fresh workdir, at commit 8f87cdb with uncommitted changes, gave to the digit), the
demo preset 15 min 18 s
(2026-12-18, peak 2.6 GB; a second fresh clone reproduced every figure of
docs/reports/sweep_demo/report.md: docs/results.md). --jobs N trains N runs side by
side (measured no faster on 2 cores: docs/performance.md). The presets
(dataset, training config, batch sizes, seeds, epochs) are experiments/sweep/config.py.
"""

from __future__ import annotations

import argparse
import os
import time

import ml_collections

from cttp_jax.rundir import io_util
from cttp_jax import timing
from cttp_jax.training import config_checks as train_config
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.evaluation import evaluate
from cttp_jax.evaluation import registry
from cttp_jax.evaluation import tsne
from experiments import common
from experiments import reports
from experiments.sweep import report as sweep_report


def _sizes(text: str) -> tuple[int, ...]:
  try:
    sizes = tuple(int(x) for x in text.split(","))
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
  if not sizes or min(sizes) <= 0:
    raise argparse.ArgumentTypeError(f"batch sizes must be positive, got {text!r}")
  return sizes


LR_SCALINGS = {"none": 0.0, "sqrt": 0.5, "linear": 1.0}  # Exponent of batch / reference_batch.


def run_config(sweep: ml_collections.ConfigDict, data_dir: str, batch_size: int, seed: int,
               num_train: int) -> ml_collections.ConfigDict:
  """The training config of one run, from the training config's own arguments, given
  common.examples_per_run pairs under the preset's schedule ('steps': those of
  sweep.reference_batch).

  With sweep.lr_scaling 'linear' or 'sqrt' the config's learning rate is
  multiplied by (batch / reference_batch) or its square root; 'none' keeps it
  for every batch, as the authors did."""
  config = common.training_config(sweep.train_config, data_dir,
                                  batch_size=batch_size, seed=seed,
                                  num_examples=common.examples_per_run(
                                      sweep, num_train, batch_size, sweep.schedule,
                                      sweep.reference_batch, what="sweep schedule"))
  scaling = sweep.get("lr_scaling", "none")
  if scaling not in LR_SCALINGS:
    raise ValueError(f"sweep lr_scaling must be one of {', '.join(LR_SCALINGS)}, got {scaling!r}")
  config.optim.learning_rate *= (batch_size / sweep.reference_batch) ** LR_SCALINGS[scaling]
  return config


def sweep_evals(sweep: ml_collections.ConfigDict, config: ml_collections.ConfigDict) -> list[str]:
  """The run's evaluators (config.evals) less the preset's skip_evals."""
  return [n for n in config.evals if n not in sweep.get("skip_evals", ())]


def run_name(sweep: ml_collections.ConfigDict, batch_size: int, seed: int) -> str:
  """A run's folder under WORKDIR/runs; schedule 'steps' and scaled-rate runs are kept apart."""
  suffix = "" if sweep.schedule == "examples" else f"_{sweep.schedule}"
  if sweep.get("lr_scaling", "none") != "none":
    suffix += f"_lr{sweep.lr_scaling}"
  return f"bs{batch_size}_seed{seed}{suffix}"


def main(argv=None) -> None:
  parser = common.make_parser("cttp-sweep", __doc__)
  parser.add_argument("--batch-sizes", type=_sizes, help="e.g. 16,32,64,128,256")
  parser.add_argument("--seeds", type=_sizes, help="e.g. 42,43,44 for error bars")
  parser.add_argument("--schedule", choices=common.SCHEDULES,
                      help="examples: the same pairs per run (the paper's, default); steps: the "
                           "same optimiser steps per run (those of the preset's reference batch)")
  parser.add_argument("--lr-scaling", choices=tuple(LR_SCALINGS),
                      help="scale the learning rate with batch / reference batch: none (the "
                           "authors', default), sqrt or linear")
  parser.add_argument("--arms", help="comma-separated further arms of the preset to run after "
                      "the main one (default: all; 'none' for none)")
  common.add_seeds_together_flag(parser)
  common.add_train_config_flag(parser)
  common.add_jobs_flag(parser)
  args = parser.parse_args(argv)
  sweep = common.load_preset("sweep", args.preset, "cttp-sweep")
  if args.arms is not None:
    names = [a[0] for a in sweep.arms]
    wanted = [] if args.arms == "none" else args.arms.split(",")
    unknown = [a for a in wanted if a not in names]
    if unknown:
      parser.error(f"--arms: {', '.join(unknown)} not among the preset's arms "
                   f"({', '.join(names) or 'none'})")
    sweep.arms = tuple(a for a in sweep.arms if a[0] in wanted)
  common.apply_train_config_flag(parser, args, sweep)
  if args.schedule:
    sweep.schedule = args.schedule
  if args.lr_scaling:
    sweep.lr_scaling = args.lr_scaling

  sweep.reuse_stale = args.reuse_stale
  if args.seeds_together is not None:
    sweep.seeds_together = args.seeds_together
  with timing.record() as timer:
    _sweep(args, sweep, timer)


def _train_and_evaluate_one(sweep, data_dir: str, workdir: str, bs: int, seed: int) -> None:
  """One run, trained and evaluated into its directory (a --jobs worker's task; the
  sweep then reads its cached results)."""
  ds = dataset_lib.open_dataset(data_dir)
  num_train = ds.num_examples("train")
  config = run_config(sweep, ds.directory, bs, seed, num_train)
  run_dir = os.path.join(workdir, "runs", run_name(sweep, bs, seed))
  common.train_run(config, run_dir, sweep.get("reuse_stale", False))
  common.evaluate_run(run_dir, ds, config, bn_modes=sweep.bn_modes,
                      other_mode_evals=sweep.other_mode_evals, evals=sweep_evals(sweep, config))


def _train_and_evaluate(sweep, ds, workdir: str, bs: int, seeds, start: float, label: str = ""):
  """Trains every seed's run at batch `bs` (together with sweep.seeds_together),
  then evaluates each: (summaries, run dirs, steps)."""
  num_train = ds.num_examples("train")
  if num_train < bs:
    raise SystemExit(f"cttp-sweep: error: batch size {bs} exceeds the {num_train} train pairs")
  run_dirs = [os.path.join(workdir, "runs", run_name(sweep, bs, seed)) for seed in seeds]
  configs = [run_config(sweep, ds.directory, bs, seed, num_train) for seed in seeds]
  common.train_runs(configs, run_dirs, together=sweep.get("seeds_together", False),
                    reuse_stale=sweep.get("reuse_stale", False))
  summaries = []
  for seed, config, run_dir in zip(seeds, configs, run_dirs):
    variants = common.evaluate_run(run_dir, ds, config, bn_modes=sweep.bn_modes,
                                   other_mode_evals=sweep.other_mode_evals,
                                   evals=sweep_evals(sweep, config))
    summaries.append(common.variants_summary(variants))
    print(f"[sweep]{' ' + label if label else ''} batch {bs} seed {seed}: {evaluate.summary_line(next(iter(variants.values())))} "
          f"({time.perf_counter() - start:.0f} s)", flush=True)
  common.release_compiled()  # The next batch size compiles its own programs.
  return summaries, run_dirs, train_config.total_steps(configs[0], num_train)


def arm_sweep(sweep: ml_collections.ConfigDict, train_config_name: str, schedule: str
              ) -> ml_collections.ConfigDict:
  """The sweep settings of a further arm: `sweep`'s, with its training config and schedule."""
  arm = ml_collections.ConfigDict(sweep.to_dict())
  arm.train_config, arm.schedule, arm.arms = train_config_name, schedule, ()
  return arm


def _run_arm(sweep, ds, workdir: str, batch_sizes, seeds, start: float, label: str = ""):
  """Every batch size's runs of one arm, trained and evaluated in workdir/runs:
  ({bs: summaries}, {bs: run dirs}, {bs: steps}, t-SNE panels)."""
  summaries, run_dirs, steps, panels = {}, {}, {}, []
  for bs in batch_sizes:
    summaries[bs], run_dirs[bs], steps[bs] = _train_and_evaluate(sweep, ds, workdir, bs, seeds,
                                                                 start, label)
    panels.append(common.tsne_panel(f"batch {bs}", os.path.join(run_dirs[bs][0], "eval")))
  return summaries, run_dirs, steps, panels


def _sweep(args, sweep, timer: timing.PhaseTimer) -> None:
  """The sweep, in order: gets the dataset; with --jobs, trains and evaluates every run
  side by side first; trains (or reads back) and evaluates the main arm's runs, then each
  further arm's; draws the curves, accuracy, trade-off and t-SNE plots; writes
  sweep_report.md, then sweep_results.json (with this invocation's time breakdown),
  and prints the verdict and where the time went."""
  start, started = time.perf_counter(), time.time()
  workdir = os.path.abspath(args.workdir)
  os.makedirs(workdir, exist_ok=True)
  batch_sizes = args.batch_sizes or sweep.batch_sizes
  seeds = args.seeds or sweep.seeds
  with timing.phase("dataset"):
    ds = common.ensure_dataset(args.data_dir, workdir, sweep.dataset)
  num_train = ds.num_examples("train")
  print(f"[sweep] dataset {ds.directory}: {num_train} train pairs "
        f"({time.perf_counter() - start:.0f} s)", flush=True)
  if args.jobs > 1:
    if sweep.get("seeds_together", False):
      raise SystemExit("cttp-sweep: error: --jobs and --seeds-together cannot be combined")
    too_large = [bs for bs in batch_sizes if bs > num_train]
    if too_large:
      raise SystemExit(f"cttp-sweep: error: batch size {too_large[0]} exceeds the {num_train} "
                       "train pairs")
    with timing.phase(f"runs side by side (--jobs {args.jobs})"):
      # The longest runs (smallest batches: most steps) first, so no worker idles at the end.
      common.in_workers(_train_and_evaluate_one, [(sweep, ds.directory, workdir, bs, seed)
                                                  for bs in sorted(batch_sizes) for seed in seeds],
                        args.jobs)
  summaries, run_dirs, steps, tsne_panels = _run_arm(sweep, ds, workdir, batch_sizes, seeds, start)
  arms = {}
  for name, arm_config, schedule, arm_sizes in sweep.get("arms", ()):
    arm = arm_sweep(sweep, arm_config, schedule)
    arm_summaries, arm_dirs, arm_steps, _ = _run_arm(
        arm, ds, os.path.join(workdir, "arms", name), arm_sizes, seeds, start, label=name)
    arms[name] = {"train_config": arm_config, "schedule": schedule, "steps": arm_steps,
                  "examples_per_run": {bs: arm_steps[bs] * bs for bs in arm_sizes},
                  "summaries": arm_summaries, "runs": arm_dirs}

  agg = reports.aggregate(summaries)
  with timing.phase("plots"):
    curves = reports.plot_learning_curves(run_dirs, os.path.join(workdir, "sweep_curves.png"))
    plots = {
        "Classification accuracy by batch size": sweep_report.plot_accuracy_bars(
            agg, os.path.join(workdir, "sweep_accuracy.png")),
        "Alignment vs discrimination": sweep_report.plot_tradeoff(
            agg, os.path.join(workdir, "sweep_tradeoff.png")),
    }
  with timing.phase("t-SNE"):
    plots["t-SNE per batch size (h)"] = tsne.tsne_grid(
        tsne_panels, os.path.join(workdir, "sweep_tsne.png"), key="h",
        tool_names=ds.tool_names, max_points=400, max_iter=750)
  if curves:
    plots["Learning curves per batch size"] = curves
  probe = common.training_config(sweep.train_config).evals.linear_probe
  meta = {"preset": sweep.preset, "train_config": sweep.train_config, "dataset": ds.directory,
          "source": ds.metadata.get("source", "real"),
          "examples_per_run": common.examples_per_run(sweep, num_train), "steps": steps,
          "schedule": sweep.schedule, "reference_batch": sweep.reference_batch,
          "lr_scaling": sweep.get("lr_scaling", "none"),
          "seeds": list(seeds), "batch_sizes": list(batch_sizes),
          "seeds_together": bool(sweep.get("seeds_together", False)),
          "probe": {k: probe[k] for k in ("learning_rate", "epochs", "batch_size")},
          "runs": run_dirs, "arms": {n: {k: v for k, v in a.items() if k != "summaries"}
                                     for n, a in arms.items()}}
  meta["provenance"] = common.report_provenance(
      [run_dirs] + [a["runs"] for a in arms.values()], started, ds)
  report = sweep_report.markdown_report(summaries, meta,
                                        {t: os.path.basename(p) for t, p in plots.items()},
                                        {n: a["summaries"] for n, a in arms.items()})
  io_util.write_text_atomic(os.path.join(workdir, "sweep_report.md"), report)
  # The breakdown of this invocation (a resumed sweep's covers only what it redid).
  meta["time_breakdown_s"] = timer.breakdown()
  meta["time_breakdown_counts"] = dict(timer.counts)
  io_util.write_json_atomic(os.path.join(workdir, "sweep_results.json"), {
      "provenance": meta["provenance"],
      "meta": {k: v for k, v in meta.items() if k != "provenance"}, "per_run": {str(bs): s for bs, s in summaries.items()},
      "aggregate": {str(bs): {k: list(v) for k, v in m.items()} for bs, m in agg.items()},
      "claims": sweep_report.claim_results(summaries),
      "verdict": sweep_report.verdict(summaries),
      "arms": {n: {"per_run": {str(bs): r for bs, r in a["summaries"].items()},
                   "claims": sweep_report.claim_results(a["summaries"]),
                   "verdict": sweep_report.verdict(a["summaries"])} for n, a in arms.items()}})
  print("\n".join(sweep_report.verdict(summaries)))
  print("[sweep] where the time went:\n" + timing.table(meta["time_breakdown_s"], timer.counts))
  print(f"[sweep] wrote {workdir}/sweep_report.md, sweep_results.json and "
        f"{', '.join(os.path.basename(p) for p in plots.values())} in "
        f"{time.perf_counter() - start:.0f} s")


def run() -> None:
  """cttp-sweep: the console entry; the runtime first (cttp_jax/runtime.py)."""
  common.console_entry("cttp-sweep", main)


if __name__ == "__main__":
  run()
