"""Steps shared by the experiments: load a preset, get a dataset, train a run, evaluate it.

Each step is resumable: a built dataset is reused, a finished run is not
retrained (an interrupted one resumes from its checkpoint), and an evaluated
run's results are read back instead of recomputed.
"""

from __future__ import annotations

import argparse
import gc
import glob
import multiprocessing
import os
import sys
import time
from typing import Any, Callable, Mapping, Sequence

import jax
import ml_collections

from cttp_jax import inference
from cttp_jax import losses
from cttp_jax import timing
from cttp_jax.configs import loader
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.evaluation import evaluate
from cttp_jax.rundir import checkpointing
from cttp_jax.rundir import config_io
from cttp_jax.rundir import io_util
from cttp_jax.rundir import metrics_writer
from cttp_jax.rundir import provenance
from cttp_jax.rundir import run_record
from cttp_jax.training import config_checks
from cttp_jax.training import cttp
from cttp_jax.training import seeds as seeds_lib
from cttp_jax.evaluation.bn_stats import available_modes, bn_stats_mode
from cttp_jax.evaluation import features as features_lib
from cttp_jax.evaluation import registry
from cttp_jax.evaluation.evaluators import tsne as tsne_evaluator
from data_prep import sensors as sensors_lib
from experiments import presets as presets_lib

STUDIES_DIR = os.path.dirname(os.path.abspath(__file__))  # experiments/<study>/config.py
# The paper's four directions (B->B, G->G, B->G, G->B): within, then across sensors.
PAPER_DIRECTIONS = tuple(d for labels in sensors_lib.direction_labels(
    sensors_lib.TOUCH2TOUCH).values() for d in labels)


def make_parser(prog: str, doc: str, presets: Sequence[str] = tuple(presets_lib.PRESETS),
                default: str = "demo") -> argparse.ArgumentParser:
  """The arguments every experiment takes; `presets`: the study's (its config's) presets."""
  parser = argparse.ArgumentParser(prog=prog, description=doc,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--preset", default=default, choices=tuple(presets),
                      help=f"{', '.join(presets)} (default {default})")
  parser.add_argument("--workdir", required=True)
  parser.add_argument("--data-dir", help="a built dataset (default: build the preset's)")
  parser.add_argument("--reuse-stale", action="store_true",
                      help="keep runs trained by other code (their code identity differs: "
                           "cttp_jax/rundir/run_record.py) instead of retraining them; the report "
                           "lists them as stale")
  return parser


def load_preset(experiment: str, preset: str, prog: str) -> ml_collections.ConfigDict:
  """experiments/<experiment>/config.py:<preset>, or exits with the config's error."""
  try:
    return loader.load_config(f"{os.path.join(STUDIES_DIR, experiment, 'config.py')}:{preset}")
  except loader.ConfigError as e:
    raise SystemExit(f"{prog}: error: {e}") from None


def training_config(spec: str, data_dir: str | None = None, **args) -> ml_collections.ConfigDict:
  """The training config `spec` ("demo" or "demo:arg", a cttp_jax/configs name) with
  more arguments (batch_size=256, ...: Python values, passed to its get_config as a
  mapping), reading the dataset at `data_dir` when given."""
  name, _, arg = spec.partition(":")
  config = loader.load_config(f"{loader.config_path(name)}" + (f":{arg}" if arg else ""),
                              args=args)
  return set_fields(config, [("data.dir", data_dir)]) if data_dir else config


def set_fields(config: ml_collections.ConfigDict, fields: Sequence[tuple[str, Any]]
               ) -> ml_collections.ConfigDict:
  """Sets dotted config fields, new ones too (loss.num_negatives, train.chunk_size);
  returns `config`."""
  with config.unlocked():
    for key, value in fields:
      *parents, leaf = key.split(".")
      node = config
      for part in parents:
        node = node[part]
      node[leaf] = value
  return config


def tsne_panel(title: str, eval_dir: str) -> tuple[str, dict]:
  """(title, {sensor: features}) of the t-SNE's splits cached in eval_dir, for
  tsne.tsne_grid: every sensor the cache holds, as the t-SNE evaluator plots them."""
  feats = {s: features_lib.load_cached(os.path.join(eval_dir, "features"), s)[0]
           for s in tsne_evaluator.SPLITS}
  return title, tsne_evaluator.panel_features(feats)


def ensure_dataset(data_dir: str | None, workdir: str, dataset_config: str,
                   num_workers: int | None = None, build_dir: str | None = None
                   ) -> dataset_lib.PairedDataset:
  """The dataset at data_dir; without one, the simulated dataset in `build_dir`
  (default workdir/data; built on first use, and again when the builder's version
  is newer than the build's, through the same builder as `cttp-data build`)."""
  if data_dir:
    return dataset_lib.open_dataset(data_dir)
  data_dir = build_dir or os.path.join(workdir, "data")
  try:
    ds = dataset_lib.open_dataset(data_dir)
    if not dataset_lib.warn_if_outdated(ds):
      return ds
    print(f"[data] rebuilding {ds.directory}: its builder version is outdated", flush=True)
  except dataset_lib.DatasetError:
    pass
  # In a child process, so that what the build holds (TFDS, the simulator's buffers) is
  # handed back before training starts (docs/performance.md, the main job's memory).
  context = multiprocessing.get_context("spawn")
  built = context.SimpleQueue()
  build = context.Process(target=_build_dataset, name="cttp-data-build",
                          args=(dataset_config, data_dir, num_workers, built))
  build.start()
  build.join()
  if build.exitcode != 0 or built.empty():
    raise SystemExit(f"building the simulated dataset {dataset_config!r} into {data_dir} failed "
                     f"(exit code {build.exitcode}; its error is above)")
  return dataset_lib.open_dataset(built.get())  # The build wrote cttp_stats.json.


def _build_dataset(dataset_config: str, data_dir: str, num_workers: int | None, built) -> None:
  """ensure_dataset's build, through the same builder as `cttp-data build`; puts the
  built version's directory on the queue `built`."""
  from data_prep.builders.synthetic_touch import synthetic_touch_dataset_builder as b  # pylint: disable=g-import-not-at-top
  builder = b.Builder(config=dataset_config, data_dir=data_dir, num_workers=num_workers)
  builder.download_and_prepare()
  built.put(str(builder.data_path))


def open_study(workdir: str, data_dir: str | None, dataset_config: str
               ) -> tuple[float, float, str, dataset_lib.PairedDataset]:
  """A study's start: (its timer, its wall-clock start, `workdir` made absolute and
  created, its dataset by `ensure_dataset`)."""
  start, started = time.perf_counter(), time.time()
  workdir = os.path.abspath(workdir)
  os.makedirs(workdir, exist_ok=True)
  return start, started, workdir, ensure_dataset(data_dir, workdir, dataset_config)


def train_run(config: ml_collections.ConfigDict, run_dir: str, reuse_stale: bool = False,
              trainer=None) -> None:
  """Trains (or resumes, or skips a finished) run; the checkpoints tell which. A stale
  run (trained by other code or another config: cttp_jax/rundir/run_record.py) is set aside
  and retrained, unless `reuse_stale` keeps one stale by its code only. `trainer`
  (default cttp.train) is called as trainer(config, run_dir)."""
  run_record.prepare(run_dir, config, reuse_stale, prog="cttp-experiment")
  with timing.phase("train (setup)"):
    (trainer or cttp.train)(config, run_dir)


def train_runs(configs: Sequence[ml_collections.ConfigDict], run_dirs: Sequence[str],
               together: bool = False, reuse_stale: bool = False) -> None:
  """`train_run` of each (config, run_dir), one after the other, or with `together`
  (configs differing in their seed only) as one program (cttp_jax/training/seeds.py):
  the run directories end up the same either way."""
  if not together:
    for config, run_dir in zip(configs, run_dirs):
      train_run(config, run_dir, reuse_stale)
    return
  for config, run_dir in zip(configs, run_dirs):
    run_record.prepare(run_dir, config, reuse_stale, prog="cttp-experiment")
  with timing.phase("train (setup)"):
    seeds_lib.train_seeds(configs, run_dirs)


def stale_runs(run_dirs: Sequence[str]) -> dict[str, str]:
  """{run directory: why it is stale} among `run_dirs` (runs kept by --reuse-stale)."""
  out = {}
  for run_dir in run_dirs:
    found = run_record.staleness(run_dir)
    if found.stale:
      out[run_dir] = found.describe()
  return out


def add_seeds_together_flag(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--seeds-together", action=argparse.BooleanOptionalAction, default=None,
                      help="train the seeds of each configuration as one program "
                           "(cttp_jax/training/seeds.py; default: the preset's seeds_together)")


def add_train_config_flag(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--train-config", help="the training config every run starts from: a "
                      "name in cttp_jax/configs, optionally 'name:arg' (default: the preset's; "
                      "e.g. reference_pose_grouped to test the paper's claims on the identity "
                      "study's best label-free setting)")


def apply_train_config_flag(parser: argparse.ArgumentParser, args, study) -> None:
  """study.train_config = --train-config, checked before any work."""
  if args.train_config:
    try:
      loader.config_path(args.train_config.partition(":")[0])
    except loader.ConfigError as e:
      parser.error(f"--train-config: {e}")
    study.train_config = args.train_config


# Where a run's evaluation lives under its directory, per held-out set (base.HELDOUT).
EVAL_DIRS = {"test": "eval", "val": "eval_val"}


def evaluate_run(run_dir: str, ds: dataset_lib.PairedDataset, config: ml_collections.ConfigDict,
                 name: str = "CTTP", bn_modes: Sequence[str] = (),
                 other_mode_evals: Sequence[str] | None = None,
                 evals: Sequence[str] | None = None,
                 heldout: str = "test") -> dict[str, dict[str, Any]]:
  """{variant: results} of the run trained with `config`, computed once (features are
  cached too): its config.evals but the t-SNE (the experiments draw their own grid)
  under its own BatchNorm statistics, and under each other mode of `bn_modes` the
  evaluators `other_mode_evals` (evaluate.evaluate_bn_modes). The first entry is the
  run's own mode. `evals` names a subset of config.evals to run instead. `heldout`
  'val' evaluates on validation data only (base.VALIDATION_SPLITS), into run_dir/eval_val,
  for choosing settings; 'test' (the final figures) into run_dir/eval."""
  out = os.path.join(run_dir, EVAL_DIRS[heldout])
  with timing.phase("load run"):
    encoder = inference.load_run(run_dir)
  path = os.path.join(out, "results.json")
  # The paper's protocol is defined on the test splits as the authors cut them.
  skip = ("tsne",) + (("paper_probe",) if heldout != "test" else ())
  selected = registry.select(config.evals, [n for n in (evals or list(config.evals))
                                            if n not in skip])
  wanted = {registry.get_evaluator(n).RESULT_KEY for n in selected}
  modes = {bn_stats_mode(encoder)} | {m for m in bn_modes if m in available_modes(encoder)}
  if os.path.exists(path):  # Reused when of this step and holding every evaluator and
    cached = evaluate.load_results(out)  # mode asked for (in its own mode: others run a subset).
    if (cached and all(r.get("encoder", {}).get("step") == encoder.step for r in cached.values())
        and wanted <= set(next(iter(cached.values())))
        and modes <= {r.get("bn_stats") for r in cached.values()}):
      return cached
  if other_mode_evals is not None:
    other_mode_evals = [n for n in other_mode_evals if n in selected]
  results = evaluate.evaluate_bn_modes(encoder, ds, out, selected, bn_modes, name=name,
                                       batch_size=config.eval_batch_size,
                                       other_mode_evals=other_mode_evals, heldout=heldout)
  evaluate.write_report(results, out)
  return results


def release_compiled() -> None:
  """Drops every compiled function (train steps, evaluators): for a study whose next
  runs have another model (the sweep's next batch size), whose programs would never be
  reused and would stay resident with the buffers they pin (docs/performance.md, the
  main job's memory). Not after every run: the seeds of one setting reuse them, and the
  tests' tiny runs would spend more time compiling than training."""
  jax.clear_caches()
  gc.collect()


def variants_summary(variants: Mapping[str, Mapping[str, Any]]) -> dict[str, float]:
  """One run's flat figures (registry.summarise) from evaluate_run's {variant: results}:
  its own BatchNorm statistics' unprefixed, every other mode's prefixed by the mode
  (`shared/unseen_grasps/within`)."""
  own = next(iter(variants.values()))
  summary = registry.summarise(own)
  for variant in variants.values():
    if variant["bn_stats"] != own["bn_stats"]:
      summary.update({f"{variant['bn_stats']}/{k}": v
                      for k, v in registry.summarise(variant).items()})
  return summary


# A run's length: a study's `epochs` passes over train (or `num_examples` pairs, where its
# preset sets it) under a schedule.
SCHEDULES = ("examples", "steps")


def examples_per_run(study: ml_collections.ConfigDict, num_train: int,
                     batch_size: int | None = None, schedule: str = "examples",
                     reference_batch: int | None = None, what: str = "schedule") -> int:
  """Pairs a run is given. Schedule 'examples' (the paper's): `study.epochs` passes over
  the `num_train` train pairs (or `study.num_examples` pairs, where a preset sets it)
  whatever the batch size, so larger batches take fewer steps. Schedule 'steps': batch
  `batch_size` takes the steps `reference_batch` takes under 'examples', so larger
  batches see more pairs and the number of updates is held. Without a batch size, the
  pairs under 'examples'. `what` names the schedule in the error for an unknown one."""
  examples = study.get("num_examples") or int(round(study.epochs * num_train))
  if schedule == "examples" or batch_size is None:
    return examples
  if schedule != "steps":
    raise ValueError(f"{what} must be one of {SCHEDULES}, got {schedule!r}")
  return (examples // reference_batch) * batch_size


# A variant (the negatives ablation's, the identity study's): (name, batch, schedule,
# fields), config fields set on the study's train_config at that batch and seed, for
# `study.epochs` passes over train; schedule 'steps' takes the steps of batch `study.small`.

def variant_config(study, variant, seed: int, data_dir: str, num_train: int
                   ) -> ml_collections.ConfigDict:
  """The training config of one variant's run at `seed`."""
  _, batch_size, schedule, fields = variant
  config = training_config(
      study.train_config, data_dir, batch_size=batch_size, seed=seed,
      num_examples=examples_per_run(study, num_train, batch_size, schedule, study.small,
                                    what="variant schedule"))
  return set_fields(config, fields)


def negatives_per_anchor(config) -> int:
  """The negatives each anchor's loss sees: loss.num_negatives, or all of its block's
  (loss.negative_block), or all of the batch's."""
  return config.loss.get("num_negatives", 0) or losses.available_negatives(
      config.loss.name, config.loss.get("negative_block", 0) or config.train.global_batch_size,
      len(config.model.sensors))


def reusable_sweep_run(sweep_dir: str | None, config, seed: int) -> str | None:
  """The sweep's run at this batch and seed that holds checkpoints of `config`: its main
  arm's (DIR/runs/bs<B>_seed<S>) or a further arm's (DIR/arms/<arm>/runs/bs<B>_seed<S>*,
  e.g. the fixed-steps arm's bs256_seed45_steps)."""
  if not sweep_dir:
    return None
  sweep_dir = os.path.abspath(sweep_dir)
  name = f"bs{config.train.global_batch_size}_seed{seed}"
  candidates = [os.path.join(sweep_dir, "runs", name)] + sorted(
      glob.glob(os.path.join(sweep_dir, "arms", "*", "runs", name))
      + glob.glob(os.path.join(sweep_dir, "arms", "*", "runs", f"{name}_*")))
  for run_dir in candidates:
    try:
      saved = config_io.config_to_dict(config_io.read_config(run_dir))
      checkpointing.check_same_config(run_dir, saved, config)
    except (OSError, ValueError):
      continue
    return run_dir
  return None


def is_trained(run_dir: str, config, num_train: int) -> bool:
  """Whether `run_dir` holds a checkpoint of the run's last step."""
  directory = checkpointing.checkpoint_dir(run_dir)
  steps = [int(d) for d in os.listdir(directory) if d.isdigit()] if os.path.isdir(directory) else []
  return bool(steps) and max(steps) >= config_checks.total_steps(config, num_train)


def run_variant(prog: str, study, variant, seeds: Sequence[int], ds, workdir: str,
                sweep_dir: str | None = None, report_only: bool = False, heldout: str = "test"
                ) -> tuple[list[dict[str, float]], list[str], list[int]]:
  """Trains (or reuses) every seed's run of one variant (as one program with
  study.seeds_together), then evaluates each on `heldout` data ('test', or 'val'
  to choose on) under its own BatchNorm statistics and study.bn_modes (for
  study.other_mode_evals; figures prefixed by the mode): (their flat figures with
  their compute, their dirs, their seeds). A variant without fields reuses the sweep's
  run in `sweep_dir` where it is this run (reusable_sweep_run). With `report_only`
  nothing is trained and a seed whose run has not reached its end is left out. `prog`
  (the console command) prefixes its errors."""
  num_train = ds.num_examples("train")
  configs = [variant_config(study, variant, seed, ds.directory, num_train) for seed in seeds]
  if configs[0].train.global_batch_size > num_train:
    raise SystemExit(f"{prog}: error: batch {configs[0].train.global_batch_size} exceeds "
                     f"the {num_train} train pairs")
  run_dirs = [(reusable_sweep_run(sweep_dir, config, seed) if not variant[3] else None)
              or os.path.join(workdir, "runs", f"{variant[0]}_seed{seed}")
              for config, seed in zip(configs, seeds)]
  if report_only:
    kept = [i for i, (c, d) in enumerate(zip(configs, run_dirs)) if is_trained(d, c, num_train)]
    configs, run_dirs, seeds = ([x[i] for i in kept] for x in (configs, run_dirs, seeds))
  else:
    train_runs(configs, run_dirs, together=study.get("seeds_together", False),
               reuse_stale=study.get("reuse_stale", False))
  summaries = []
  for config, seed, run_dir in zip(configs, seeds, run_dirs):
    variants = evaluate_run(run_dir, ds, config, evals=study.evals, heldout=heldout,
                            bn_modes=study.get("bn_modes", ()),
                            other_mode_evals=study.get("other_mode_evals", None))
    steps = config_checks.total_steps(config, num_train)
    metrics = metrics_writer.read_metrics(run_dir)
    summaries.append(dict(variants_summary(variants), steps=steps,
                          pairs_seen=steps * config.train.global_batch_size,
                          train_s=float(sum(m.get("train_s", 0.0) for m in metrics)),
                          negatives=negatives_per_anchor(config),
                          bn_batch=config.train.get("chunk_size", 0)
                          or config.train.global_batch_size, seed=seed))
  return summaries, run_dirs, list(seeds)


def report_provenance(run_dirs, started: float,
                      ds: dataset_lib.PairedDataset | Sequence[dataset_lib.PairedDataset] | None = None
                      ) -> dict[str, Any]:
  """What a study's results JSON and report carry at the top (cttp_jax/rundir/provenance.py):
  the code, machine and command, this invocation's wall time, the data (each dataset, where
  the runs read more than one), and the runs kept though stale (--reuse-stale).
  `run_dirs`: any nesting of lists / dicts of paths; `started`: time.time() at the command's
  start."""
  flat: list[str] = []

  def collect(x):
    if isinstance(x, str):
      flat.append(x)
    elif isinstance(x, dict):
      for v in x.values():
        collect(v)
    elif isinstance(x, (list, tuple)):
      for v in x:
        collect(v)

  collect(run_dirs)
  out = dict(provenance.header(started=started), wall_s=round(time.time() - started, 1),
             stale_runs=stale_runs(flat))
  if ds is not None:
    out["data"] = "; ".join(f"{d.metadata.get('source', 'real')} data, {d.directory}"
                            for d in (ds if isinstance(ds, (list, tuple)) else [ds]))
  return out


def provenance_markdown(head: dict[str, Any]) -> str:
  """The report's 'How this was made' paragraph and, if any, its list of stale runs."""
  text = provenance.markdown_header(head, head.get("wall_s"), head.get("data"))
  stale = head.get("stale_runs") or {}
  if stale:
    text += ("\n\n**Stale runs kept (--reuse-stale): their figures come from other code.**\n\n"
             + "\n".join(f"- `{run}`: {why}" for run, why in sorted(stale.items())))
  return text


def command_line(prog: str, argv: Sequence[str] | None) -> str:
  """The command as typed: `prog` and its arguments (`argv`, default the process's)."""
  return " ".join([prog, *(argv if argv is not None else sys.argv[1:])])


def write_results(workdir: str, stem: str, tag: str, start: float, results: Mapping[str, Any],
                  report: Callable[[], str]) -> None:
  """A study's outputs, in order: WORKDIR/<stem>_results.json (`results`), then
  WORKDIR/<stem>_report.md (the text `report()` makes once the JSON is written), then
  the line '[<tag>] wrote ...' with the seconds since `start` (time.perf_counter())."""
  io_util.write_json_atomic(os.path.join(workdir, f"{stem}_results.json"), results)
  io_util.write_text_atomic(os.path.join(workdir, f"{stem}_report.md"), report())
  print(f"[{tag}] wrote {workdir}/{stem}_report.md in {time.perf_counter() - start:.0f} s")


def add_jobs_flag(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--jobs", type=int, default=1,
                      help="train and evaluate this many runs side by side, each process "
                           "pinned to its own share of the cores (docs/performance.md); "
                           "default 1: one run at a time on every core")


def _pin_worker(counter, jobs: int) -> None:
  """Gives worker i of `jobs` its own share of this process's cores, before JAX starts
  (XLA sizes its thread pools by the cores the process may run on)."""
  with counter.get_lock():
    index = counter.value
    counter.value += 1
  cores = sorted(os.sched_getaffinity(0))
  share = max(1, len(cores) // jobs)
  mine = cores[(index % jobs) * share:(index % jobs + 1) * share] or cores
  os.sched_setaffinity(0, mine)


def in_workers(fn, tasks: Sequence[tuple], jobs: int) -> list:
  """[fn(*task) for task in tasks], in `jobs` fresh processes side by side (each pinned
  to its share of the cores), in order; raises the first task's error."""
  import concurrent.futures  # pylint: disable=g-import-not-at-top
  import multiprocessing  # pylint: disable=g-import-not-at-top
  if jobs <= 1 or len(tasks) <= 1:
    return [fn(*task) for task in tasks]
  context = multiprocessing.get_context("spawn")  # No JAX state is forked.
  counter = context.Value("i", 0)
  with concurrent.futures.ProcessPoolExecutor(min(jobs, len(tasks)), mp_context=context,
                                              initializer=_pin_worker,
                                              initargs=(counter, jobs)) as pool:
    futures = [pool.submit(fn, *task) for task in tasks]
    return [f.result() for f in futures]


def console_entry(prog: str, main) -> None:
  """What every study's console command does: the runtime first (cttp_jax/runtime.py,
  before JAX starts), warnings as `prog: warning: ...`, then main(argv); an interrupted
  training ends in one line."""
  from cttp_jax import runtime  # pylint: disable=g-import-not-at-top
  from cttp_jax.cli import common as cli_common  # pylint: disable=g-import-not-at-top
  runtime.setup()
  cli_common.show_warnings_as(prog)  # `prog: warning: ...`, one line each.
  with cli_common.on_interrupt(prog):  # Ctrl-C: one line, the run resumable.
    main(sys.argv[1:])
