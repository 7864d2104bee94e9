"""Steps shared by the experiments: load a preset, get a dataset, train a run, evaluate it.

Each step is resumable: a built dataset is reused, a finished run is not
retrained (an interrupted one resumes from its checkpoint), and an evaluated
run's results are read back instead of recomputed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any, Mapping, Sequence

import ml_collections

from cttp_jax import inference
from cttp_jax import timing
from cttp_jax.configs import loader
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.evaluation import evaluate
from cttp_jax.rundir import provenance
from cttp_jax.rundir import run_record
from cttp_jax.training import cttp
from cttp_jax.training import seeds as seeds_lib
from cttp_jax.evaluation.bn_stats import available_modes, bn_stats_mode
from cttp_jax.evaluation import features as features_lib
from cttp_jax.evaluation import registry
from cttp_jax.evaluation.evaluators import tsne as tsne_evaluator
from experiments import presets as presets_lib

STUDIES_DIR = os.path.dirname(os.path.abspath(__file__))  # experiments/<study>/config.py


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


def tsne_panel(title: str, eval_dir: str) -> tuple[str, dict, dict]:
  """(title, Bubble features, GelSlim features) of the t-SNE's splits cached in eval_dir."""
  feats = {s: features_lib.load_cached(os.path.join(eval_dir, "features"), s)[0]
           for s in tsne_evaluator.SPLITS}
  both = tsne_evaluator.panel_features(feats)
  return title, both["bubble"], both["gelslim"]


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
  from data_prep.builders.synthetic_touch import synthetic_touch_dataset_builder as b  # pylint: disable=g-import-not-at-top
  builder = b.Builder(config=dataset_config, data_dir=data_dir, num_workers=num_workers)
  builder.download_and_prepare()
  return dataset_lib.open_dataset(str(builder.data_path))  # The build wrote cttp_stats.json.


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


def report_provenance(run_dirs, started: float, ds: dataset_lib.PairedDataset | None = None
                      ) -> dict[str, Any]:
  """What a study's results JSON and report carry at the top (cttp_jax/rundir/provenance.py):
  the code, machine and command, this invocation's wall time, the data, and the runs
  kept though stale (--reuse-stale). `run_dirs`: any nesting of lists / dicts of paths;
  `started`: time.time() at the command's start."""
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
    out["data"] = (f"{ds.metadata.get('source', 'real')} data, {ds.directory}")
  return out


def provenance_markdown(head: dict[str, Any]) -> str:
  """The report's 'How this was made' paragraph and, if any, its list of stale runs."""
  text = provenance.markdown_header(head, head.get("wall_s"), head.get("data"))
  stale = head.get("stale_runs") or {}
  if stale:
    text += ("\n\n**Stale runs kept (--reuse-stale): their figures come from other code.**\n\n"
             + "\n".join(f"- `{run}`: {why}" for run, why in sorted(stale.items())))
  return text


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
