r"""The sensor-count study: does aligning a third sensor help CTTP, and can it bridge two?

  cttp-sensors --preset reference --workdir runs/sensors      # builds large3 when no --data-dir
  cttp-sensors --preset tiny --workdir /tmp/sensors_tiny      # seconds per run (tests)
  cttp-sensors --preset reference --budget steps --seeds 42 --workdir runs/sensors_steps

The paper's open question (its limitations): "whether aligning the latent spaces
of more than two tactile sensors would improve CTTP generalization". Each model
of the preset (experiments/sensor_count/config.py: bubble_gelslim, all_three,
digit_bridge) is trained for every seed with the same compute (sensor images
encoded), evaluated on Bubble <-> GelSlim and on every pair of its sensors, and
then WORKDIR holds sensor_count_results.json, sensor_count_report.md (tables
with 95% intervals and a plain-words verdict per question), the accuracy bars
(sensor_count_bg.png) and each three-sensor model's K x K heat map
(sensor_count_pairs_<model>.png) and the learning curves (sensor_count_curves.png).
Resumable: finished runs are not retrained,
an interrupted one resumes, evaluated runs are read back.
"""

from __future__ import annotations

import os
import time
from typing import Any, Sequence

from cttp_jax.configs import common as configs_common
from cttp_jax.evaluation import registry
from cttp_jax.rundir import metrics_writer
from cttp_jax.training import config_checks
from experiments import common
from experiments.sensor_count import report as report_lib


BUDGETS = ("images", "steps")


def examples_per_run(study, num_sensors: int, num_train: int, budget: str = "images") -> int:
  """Pairs a model of `num_sensors` sensors sees: `epochs` passes for a model of
  `budget_sensors`, scaled so that every model encodes as many sensor images
  (budget 'images'); or, with budget 'steps', every model the two-sensor
  model's passes under 'images' (the same steps, so more images for more sensors)."""
  if budget not in BUDGETS:
    raise ValueError(f"budget must be one of {BUDGETS}, got {budget!r}")
  sensors = num_sensors if budget == "images" else 2
  return int(round(study.epochs * num_train * study.budget_sensors / sensors))


def run_config(study, model: Sequence[Any], seed: int, data_dir: str, num_train: int,
               budget: str = "images"):
  """The training config of one model's run at `seed`."""
  _, sensors, pairs = model
  examples = examples_per_run(study, len(sensors), num_train, budget)
  config = common.training_config(study.train_config, data_dir, seed=seed,
                                  num_examples=examples)
  common.set_fields(config, [("model.sensors", tuple(sensors)), ("loss.pairs", pairs)])
  configs_common.add_sensor_pairs_eval(config)
  return config


def run_model(study, model, ds, workdir: str, budget: str = "images"
              ) -> tuple[list[dict[str, float]], list[str]]:
  """Trains (or resumes) and evaluates every seed's run of one model: (their flat
  figures, with steps and training time, and their directories)."""
  num_train = ds.num_examples("train")
  configs = [run_config(study, model, seed, ds.directory, num_train, budget)
             for seed in study.seeds]
  run_dirs = [os.path.join(workdir, "runs", f"{model[0]}_seed{seed}") for seed in study.seeds]
  common.train_runs(configs, run_dirs, reuse_stale=study.get("reuse_stale", False))
  summaries = []
  for config, seed, run_dir in zip(configs, study.seeds, run_dirs):
    results = next(iter(common.evaluate_run(run_dir, ds, config, evals=study.evals).values()))
    steps = config_checks.total_steps(config, num_train)
    metrics = metrics_writer.read_metrics(run_dir)
    summaries.append(dict(registry.summarise(results), steps=steps, seed=seed,
                          batch_size=config.train.global_batch_size,
                          images_encoded=steps * config.train.global_batch_size * len(model[1]),
                          train_s=float(sum(m.get("train_s", 0.0) for m in metrics))))
  return summaries, run_dirs


def main(argv=None) -> None:
  parser = common.make_parser("cttp-sensors", __doc__, ("reference", "demo", "tiny"))
  parser.set_defaults(preset="reference")
  parser.add_argument("--only", help="comma-separated models to run (default: all)")
  parser.add_argument("--budget", choices=BUDGETS, default="images",
                      help="images: every model encodes as many sensor images (the study's); "
                      "steps: every model takes the two-sensor model's steps")
  parser.add_argument("--seeds", help="comma-separated seeds (default: the preset's)")
  args = parser.parse_args(argv)
  study = common.load_preset("sensor_count", args.preset, "cttp-sensors")
  study.reuse_stale = args.reuse_stale
  if args.seeds:
    study.seeds = tuple(int(s) for s in args.seeds.split(","))
  models = [m for m in study.models if not args.only or m[0] in args.only.split(",")]
  if not models:
    parser.error(f"--only {args.only!r} names none of {[m[0] for m in study.models]}")
  start, started, workdir, ds = common.open_study(args.workdir, args.data_dir, study.dataset)
  needed = {s for _, sensors, _ in models for s in sensors}
  if not needed <= set(ds.sensor_names):
    raise SystemExit(f"cttp-sensors: error: {ds.directory} holds the sensors {ds.sensor_names}; "
                     f"the study needs {sorted(needed)} (build it: cttp-data build synthetic "
                     f"--config {study.dataset} --data-dir DIR)")
  summaries, run_dirs = {}, {}
  for model in models:
    summaries[model[0]], run_dirs[model[0]] = run_model(study, model, ds, workdir, args.budget)
    for summary in summaries[model[0]]:
      print(f"[sensors] {model[0]} seed {summary['seed']}: Bubble<->GelSlim across (unseen "
            f"grasps) {summary['unseen_grasps/across']:.1f} "
            f"({time.perf_counter() - start:.0f} s)", flush=True)
  figures = report_lib.plots(summaries, {m[0]: m[1] for m in models}, run_dirs, workdir)
  meta = {"preset": study.preset, "dataset": ds.record(),
          "source": ds.metadata.get("source", "real"), "train_config": study.train_config,
          "epochs_three_sensors": study.epochs, "seeds": list(study.seeds),
          "budget": args.budget,
          "models": [list(m[:1]) + [list(m[1]), m[2]] for m in models],
          "command": common.command_line("cttp-sensors", argv),
          "runs": run_dirs, "wall_s": time.perf_counter() - start}
  verdicts = report_lib.verdicts(summaries)
  meta["provenance"] = common.report_provenance(run_dirs, started, ds)
  common.write_results(
      workdir, "sensor_count", "sensors", start,
      {"provenance": meta["provenance"], "meta": meta, "per_run": summaries, "verdicts": verdicts},
      lambda: report_lib.markdown_report(summaries, {m[0]: m[1] for m in models}, verdicts, meta,
                                         figures))


def run() -> None:
  """cttp-sensors: the console entry; the runtime first (cttp_jax/runtime.py)."""
  common.console_entry("cttp-sensors", main)


if __name__ == "__main__":
  run()
