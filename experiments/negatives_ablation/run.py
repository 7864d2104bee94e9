r"""The negatives ablation: what lowers cross-sensor accuracy at a large batch?

  cttp-ablation --preset reference --data-dir DATA_LARGE --workdir runs/ablation \
      --reuse-sweep runs/sweep_reference
  cttp-ablation --preset tiny --workdir /tmp/ablation_tiny       # seconds per run (tests)

The paper explains its batch-256 drop by "the ratio of negative to positive
samples"; its batch also sets BatchNorm's batch and the number of steps. Each
variant of the preset (experiments/negatives_ablation/config.py) moves one of
them; every run is trained, evaluated (linear probe and kNN within/across for
unseen grasps and tools, retrieval, alignment) and then WORKDIR holds
ablation_results.json, ablation_report.md (a table per question with 95%
intervals, a verdict per candidate cause) and a plot per question
(ablation_<question>.png). Resumable: finished runs are not retrained, an
interrupted one resumes. --reuse-sweep DIR takes a plain run from the batch-size
sweep in DIR (DIR/runs/bs<B>_seed<S>) when its config is this run's.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Mapping, Sequence

from cttp_jax.evaluation import plots
from cttp_jax.rundir import checkpointing
from cttp_jax.rundir import config_io
from cttp_jax.rundir import io_util
from cttp_jax.rundir import metrics_writer
from cttp_jax.training import config_checks
from experiments import common
from experiments.negatives_ablation import report as negatives_report
from experiments import reports


def examples_per_run(ablation, batch_size: int, schedule: str, num_train: int) -> int:
  """Pairs a run sees: `epochs` passes over train ('examples', the paper's), or the
  steps batch `small` takes so, at this batch ('steps')."""
  examples = int(round(ablation.epochs * num_train))
  if schedule == "examples":
    return examples
  if schedule == "steps":
    return (examples // ablation.small) * batch_size
  raise ValueError(f"variant schedule must be 'examples' or 'steps', got {schedule!r}")


def run_config(ablation, variant, seed: int, data_dir: str, num_train: int):
  """The training config of one variant's run."""
  _, batch_size, schedule, fields = variant
  config = common.training_config(
      ablation.train_config, data_dir, batch_size=batch_size, seed=seed,
      num_examples=examples_per_run(ablation, batch_size, schedule, num_train))
  return common.set_fields(config, fields)


def seeds_of(ablation, name: str) -> tuple[int, ...]:
  """Every seed for the variants of the first two questions, few_seeds for the rest."""
  first_two = {v for _, _, names in ablation.questions[:2] for v in names}
  return tuple(ablation.seeds if name in first_two else ablation.few_seeds)


def reusable_sweep_run(sweep_dir: str | None, config, seed: int) -> str | None:
  """The sweep's run at this batch and seed, if it holds checkpoints of `config`."""
  if not sweep_dir:
    return None
  run_dir = os.path.join(os.path.abspath(sweep_dir), "runs",
                         f"bs{config.train.global_batch_size}_seed{seed}")
  try:
    saved = config_io.config_to_dict(config_io.read_config(run_dir))
    checkpointing.check_same_config(run_dir, saved, config)
  except (OSError, ValueError):
    return None
  return run_dir


def is_trained(run_dir: str, config, num_train: int) -> bool:
  """Whether `run_dir` holds a checkpoint of the run's last step."""
  directory = checkpointing.checkpoint_dir(run_dir)
  steps = [int(d) for d in os.listdir(directory) if d.isdigit()] if os.path.isdir(directory) else []
  return bool(steps) and max(steps) >= config_checks.total_steps(config, num_train)


def run_variant(ablation, variant, seeds: Sequence[int], ds, workdir: str,
                sweep_dir: str | None, report_only: bool = False, heldout: str = "test"
                ) -> tuple[list[dict[str, float]], list[str], list[int]]:
  """Trains (or reuses) every seed's run of one variant (as one program with
  ablation.seeds_together), then evaluates each on `heldout` data ('test', or 'val'
  to choose on) under its own BatchNorm statistics and ablation.bn_modes (for
  ablation.other_mode_evals; figures prefixed by the mode): (their flat figures with
  their compute, their dirs, their seeds). With `report_only` nothing is trained and a
  seed whose run has not reached its end is left out."""
  num_train = ds.num_examples("train")
  configs = [run_config(ablation, variant, seed, ds.directory, num_train) for seed in seeds]
  if configs[0].train.global_batch_size > num_train:
    raise SystemExit(f"cttp-ablation: error: batch {configs[0].train.global_batch_size} exceeds "
                     f"the {num_train} train pairs")
  run_dirs = [(reusable_sweep_run(sweep_dir, config, seed) if not variant[3] else None)
              or os.path.join(workdir, "runs", f"{variant[0]}_seed{seed}")
              for config, seed in zip(configs, seeds)]
  if report_only:
    kept = [i for i, (c, d) in enumerate(zip(configs, run_dirs)) if is_trained(d, c, num_train)]
    configs, run_dirs, seeds = ([x[i] for i in kept] for x in (configs, run_dirs, seeds))
  else:
    common.train_runs(configs, run_dirs, together=ablation.get("seeds_together", False),
                      reuse_stale=ablation.get("reuse_stale", False))
  summaries = []
  for config, seed, run_dir in zip(configs, seeds, run_dirs):
    variants = common.evaluate_run(run_dir, ds, config, evals=ablation.evals, heldout=heldout,
                                   bn_modes=ablation.get("bn_modes", ()),
                                   other_mode_evals=ablation.get("other_mode_evals", None))
    steps = config_checks.total_steps(config, num_train)
    metrics = metrics_writer.read_metrics(run_dir)
    summaries.append(dict(common.variants_summary(variants), steps=steps,
                          pairs_seen=steps * config.train.global_batch_size,
                          train_s=float(sum(m.get("train_s", 0.0) for m in metrics)),
                          negatives=negatives_report.negatives_per_anchor(config),
                          bn_batch=config.train.get("chunk_size", 0)
                          or config.train.global_batch_size, seed=seed))
  return summaries, run_dirs, list(seeds)


def plot_question(summaries: Mapping[str, Sequence[Mapping[str, float]]], names: Sequence[str],
                  title: str, path: str) -> str:
  """The paper's four accuracy groups, one bar per variant (std over seeds)."""
  agg = reports.aggregate({n: summaries[n] for n in names})
  return plots.grouped_accuracy_bars({n: agg[n] for n in names}, path, title)


def main(argv=None) -> None:
  parser = common.make_parser("cttp-ablation", __doc__, ("reference", "demo", "tiny"))
  parser.set_defaults(preset="reference")
  parser.add_argument("--reuse-sweep", help="a batch-size sweep's workdir whose plain runs "
                      "(same config) are reused instead of retrained")
  parser.add_argument("--only", help="comma-separated questions to run (default: all)")
  parser.add_argument("--variants", help="comma-separated variants to run, of those the "
                      "questions name (default: all; e.g. to run the cheapest first)")
  parser.add_argument("--report-only", action="store_true",
                      help="train nothing: report the runs trained to their end (the report "
                      "lists the others as not run)")
  common.add_seeds_together_flag(parser)
  common.add_train_config_flag(parser)
  args = parser.parse_args(argv)
  ablation = common.load_preset("negatives_ablation", args.preset, "cttp-ablation")
  common.apply_train_config_flag(parser, args, ablation)
  ablation.reuse_stale = args.reuse_stale
  if args.seeds_together is not None:
    ablation.seeds_together = args.seeds_together
  questions = [q for q in ablation.questions
               if not args.only or q[0] in args.only.split(",")]
  if not questions:
    parser.error(f"--only {args.only!r} names none of {[q[0] for q in ablation.questions]}")
  start, started = time.perf_counter(), time.time()
  workdir = os.path.abspath(args.workdir)
  os.makedirs(workdir, exist_ok=True)
  ds = common.ensure_dataset(args.data_dir, workdir, ablation.dataset)
  by_name = {v[0]: v for v in ablation.variants}
  if args.variants:
    unknown = set(args.variants.split(",")) - set(by_name)
    if unknown:
      parser.error(f"--variants: unknown {sorted(unknown)}; known: {sorted(by_name)}")
    questions = [(q, title, [n for n in names if n in args.variants.split(",")])
                 for q, title, names in questions]
  summaries, run_dirs, not_run = {}, {}, []
  for name in dict.fromkeys(n for _, _, names in questions for n in names):
    seeds = seeds_of(ablation, name)
    summaries[name], run_dirs[name], done = run_variant(
        ablation, by_name[name], seeds, ds, workdir, args.reuse_sweep, args.report_only)
    not_run += [f"{name} seed {seed}" for seed in seeds if seed not in done]
    for seed, summary in zip(done, summaries[name]):
      print(f"[ablation] {name} seed {seed}: across (unseen grasps) "
            f"{summary['unseen_grasps/across']:.1f} ({time.perf_counter() - start:.0f} s)",
            flush=True)
  summaries = {n: runs for n, runs in summaries.items() if runs}
  questions = [(q, title, [n for n in names if n in summaries]) for q, title, names in questions]
  questions = [(q, title, names) for q, title, names in questions if names]
  figures = {title: os.path.basename(plot_question(
      summaries, names, f"{title}: linear probe on h", os.path.join(workdir, f"ablation_{q}.png")))
      for q, title, names in questions}
  meta = {"preset": ablation.preset, "dataset": ds.directory,
          "source": ds.metadata.get("source", "real"), "train_config": ablation.train_config,
          "small": ablation.small, "epochs": ablation.epochs, "seeds": list(ablation.seeds),
          "few_seeds": list(ablation.few_seeds), "command": " ".join(["cttp-ablation", *(
              argv if argv is not None else sys.argv[1:])]),
          "runs": run_dirs, "not_run": not_run, "wall_s": time.perf_counter() - start}
  verdicts = negatives_report.verdicts(summaries, ablation.small)
  meta["provenance"] = common.report_provenance(run_dirs, started, ds)
  io_util.write_json_atomic(os.path.join(workdir, "ablation_results.json"),
                            {"provenance": meta["provenance"], "meta": meta, "per_run": summaries,
                             "verdicts": verdicts})
  report = negatives_report.markdown_report(summaries, questions, verdicts, meta, figures)
  io_util.write_text_atomic(os.path.join(workdir, "ablation_report.md"), report)
  print(f"[ablation] wrote {workdir}/ablation_report.md in {time.perf_counter() - start:.0f} s")


def run() -> None:
  """cttp-ablation: the console entry; the runtime first (cttp_jax/runtime.py)."""
  common.console_entry("cttp-ablation", main)


if __name__ == "__main__":
  run()
