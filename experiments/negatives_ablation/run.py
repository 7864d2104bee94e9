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
interrupted one resumes. --reuse-sweep DIR takes a run from the batch-size sweep in
DIR (DIR/runs/bs<B>_seed<S>, or a further arm's DIR/arms/<arm>/runs/bs<B>_seed<S>*)
when its config is this run's.
"""

from __future__ import annotations

import os
import time
from typing import Mapping, Sequence

from cttp_jax.evaluation import plots
from experiments import common
from experiments.negatives_ablation import report as negatives_report
from experiments import reports


def seeds_of(ablation, name: str) -> tuple[int, ...]:
  """Every seed for the variants of the first two questions, few_seeds for the rest."""
  first_two = {v for _, _, names in ablation.questions[:2] for v in names}
  return tuple(ablation.seeds if name in first_two else ablation.few_seeds)


def plot_question(summaries: Mapping[str, Sequence[Mapping[str, float]]], names: Sequence[str],
                  title: str, path: str) -> str:
  """The paper's four accuracy groups, one bar per variant (std over seeds)."""
  agg = reports.aggregate({n: summaries[n] for n in names})
  return plots.grouped_accuracy_bars({n: agg[n] for n in names}, path, title)


def main(argv=None) -> None:
  """cttp-ablation: parses the flags and loads the preset; picks the questions (--only)
  and their variants (--variants); gets the dataset; trains and evaluates every variant
  at its seeds (common.run_variant; --reuse-sweep, --report-only); draws a plot per
  question; writes ablation_results.json, then ablation_report.md with the verdicts."""
  parser = common.make_parser("cttp-ablation", __doc__, ("reference", "xlarge", "demo", "tiny"))
  parser.set_defaults(preset="reference")
  parser.add_argument("--reuse-sweep", help="a batch-size sweep's workdir whose runs (its "
                      "main arm's or a further arm's, of the same config) are reused instead "
                      "of retrained")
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
  start, started, workdir, ds = common.open_study(args.workdir, args.data_dir, ablation.dataset)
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
    summaries[name], run_dirs[name], done = common.run_variant(
        "cttp-ablation", ablation, by_name[name], seeds, ds, workdir, args.reuse_sweep, args.report_only)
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
          "few_seeds": list(ablation.few_seeds),
          "command": common.command_line("cttp-ablation", argv),
          "runs": run_dirs, "not_run": not_run, "wall_s": time.perf_counter() - start}
  verdicts = negatives_report.verdicts(summaries, ablation.small)
  meta["provenance"] = common.report_provenance(run_dirs, started, ds)
  common.write_results(
      workdir, "ablation", "ablation", start,
      {"provenance": meta["provenance"], "meta": meta, "per_run": summaries, "verdicts": verdicts},
      lambda: negatives_report.markdown_report(summaries, questions, verdicts, meta, figures))


def run() -> None:
  """cttp-ablation: the console entry; the runtime first (cttp_jax/runtime.py)."""
  common.console_entry("cttp-ablation", main)


if __name__ == "__main__":
  run()
