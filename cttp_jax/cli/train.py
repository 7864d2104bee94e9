r"""cttp-train: CTTP pretraining from a config file.

  cttp-train --config cttp_jax/configs/demo.py --data-dir DIR --workdir RUN \
      [--config.train.global_batch_size=128 ...]

--config SPEC is `path/to/config.py[:key=value,...]`: the file's get_config()
builds the config, and the text after the colon is passed to it as its
argument (e.g. `cttp_jax/configs/demo.py:batch_size=256`, where the file
reads it). Each `--config.a.b=value` then sets one field, parsed by the type
of the value it replaces (cttp_jax/configs/loader.py).

Rerunning the same command on the same workdir resumes from its last
checkpoint; a damaged newest checkpoint is moved aside for the newest good one.
A run holds its workdir's lock: a second run on it stops at once, naming the
first. For several hosts, pass --multihost (or set the JAX_COORDINATOR_*
environment) on every host: jax.distributed.initialize() is called first.
Errors in the input end in one line, `cttp-train: error: ...` (--debug: with
the traceback); the whole config is checked before any data is read.
"""

from __future__ import annotations

import contextlib
import os
import sys
import textwrap
import time
from typing import Callable

from cttp_jax import runtime
from cttp_jax.cli import common
from cttp_jax.configs import loader

PROG = "cttp-train"
_OVERRIDE = "--config."


def parse_args(argv, prog: str = PROG, doc: str = __doc__, kind: str = "cttp"):
  """argv -> (the parsed arguments, the `a.b=value` config overrides in order).

  The arguments of every command that trains from a config file (cttp-train, cttp-t3-train);
  `kind` ('cttp' or 't3': loader.presets) picks the presets its --help lists.
  """
  parser = common.ArgumentParser(prog, doc)
  parser.add_argument("--config", required=True, metavar="SPEC",
                      help="path/to/config.py[:key=value,...]: a config file and the "
                           "argument its get_config() takes; or a preset's name "
                           "(tiny, demo[:key=value,...], ...: listed below)")
  parser.add_argument("--data-dir", help="built dataset directory (TFDS); sets config.data.dir")
  parser.add_argument("--workdir", required=True, help="run directory: checkpoints, logs, config")
  parser.add_argument("--reuse-stale", action="store_true",
                      help="resume a run trained by other code (another code identity, "
                           "cttp_jax/rundir/run_record.py) instead of setting it aside and "
                           "training afresh")
  parser.add_argument("--extend", action="store_true",
                      help="continue a run (finished or not) for the length now given, e.g. "
                           "--config.train.num_examples=..., when only its length differs "
                           "(constant learning rate only); recorded in RUN/provenance.json")
  parser.add_argument("--multihost", action="store_true",
                      help="call jax.distributed.initialize() first")
  parser.epilog = ("--config.a.b=value (any number, applied in order after SPEC): sets one\n"
                   "  config field, typed like its default, e.g. --config.train.num_epochs=50\n"
                   "  (a run's length is train.num_epochs or train.num_examples: setting one\n"
                   "  sets the other to 0)\n\n"
                   "presets (cttp_jax/configs/NAME.py; --config NAME):\n"
                   + "\n".join(_preset_lines(kind)))
  args, rest = parser.parse_known_args(argv)
  overrides = []
  for item in rest:
    if not item.startswith(_OVERRIDE):
      parser.error(f"unrecognized argument {item!r}")
    if "=" not in item:
      parser.error(f"{item}: expected {item}=value")
    overrides.append(item[len(_OVERRIDE):])
  return args, overrides


def _preset_lines(kind: str) -> list[str]:
  """One entry per preset of `kind`: its name, then its description wrapped beside it
  (below it, for a name too long for the column)."""
  lines = []
  for name, text in loader.presets(kind).items():
    wrapped = textwrap.wrap(text, 76) or [""]
    if len(name) > 12:
      lines.append(f"  {name}")
    else:
      lines.append(f"  {name:<12} {wrapped.pop(0)}")
    lines += [f"  {'':<12} {line}" for line in wrapped]
  return lines


# What each kind of training command trains, and the command that trains the other kind.
_KINDS = {"cttp": ("a CTTP config", "cttp-train"), "t3": ("a T3 config", "cttp-t3-train")}


def config_check(kind: str) -> Callable:
  """load_config's check for a command training configs of `kind` ('cttp' or 't3'): a
  config of the other kind names the command that trains it; every field must be known
  (loader.check_known_fields: a misspelt one names the nearest)."""
  def check(config, source: str) -> None:
    found = "t3" if "pretraining" in config else "cttp"
    if found != kind:
      what, command = _KINDS[found]
      raise loader.ConfigError(f"config file {source!r} is {what} (it "
                               f"{'has' if found == 't3' else 'lacks'} config.pretraining); "
                               f"train it with {command}")
    if kind == "t3":
      from cttp_jax.configs import t3 as t3_config  # pylint: disable=g-import-not-at-top
      known = t3_config.known_fields()
    else:
      from cttp_jax.configs import common as config_common  # pylint: disable=g-import-not-at-top
      known = config_common.known_fields()
    loader.check_known_fields(config, known, source)
  return check


def train_command(argv, prog: str, doc: str, train_fn: Callable, after: Callable | None = None,
                  kind: str = "cttp") -> dict:
  """What every training command does: parse, load the config (of `kind`: config_check),
  train in --workdir with `train_fn(config, workdir)`, then (on the lead process)
  `after(config, workdir, summary)`; prints and returns the summary. Bad input ends in one
  line (cli/common.py)."""
  args, overrides = parse_args(argv, prog, doc, kind)
  with common.exit_on_user_error(prog, args.debug):
    config = loader.load_config(args.config, overrides, check=config_check(kind))
    import jax  # pylint: disable=g-import-not-at-top
    if args.multihost:
      jax.distributed.initialize()
    if args.data_dir:
      config.data.dir = os.path.abspath(args.data_dir)
    workdir = os.path.abspath(args.workdir)
    from cttp_jax.rundir import checkpointing  # pylint: disable=g-import-not-at-top
    from cttp_jax.rundir import run_record  # pylint: disable=g-import-not-at-top
    if args.extend and config.optim.schedule != "constant":
      raise ValueError(f"--extend needs config.optim.schedule 'constant'; a "
                       f"{config.optim.schedule!r} schedule's past steps depended on the old length")
    started = time.perf_counter()
    with checkpointing.extending() if args.extend else contextlib.nullcontext():
      if jax.process_index() == 0:
        run_record.prepare(workdir, config, args.reuse_stale, prog=prog)
      summary = train_fn(config, workdir)
    if args.extend and jax.process_index() == 0 and summary["start_step"] < summary["steps"]:
      run_record.record_extension(workdir, summary["start_step"], summary["steps"])
    del summary["state"]
    summary["wall_s"] = round(time.perf_counter() - started, 1)
    if jax.process_index() == 0:
      if after is not None:
        after(config, workdir, summary)
      from cttp_jax.rundir import io_util  # pylint: disable=g-import-not-at-top
      io_util.write_json_atomic(os.path.join(workdir, SUMMARY_FILE), summary)
      print(summary_text(prog, summary))
  return summary


SUMMARY_FILE = "train_summary.json"


def summary_text(prog: str, summary: dict) -> str:
  """The few lines a person reads at the end: what ran, the loss, where it is, what next."""
  from cttp_jax.rundir import provenance  # pylint: disable=g-import-not-at-top
  workdir = summary["workdir"]
  start = summary.get("start_step", 0)
  steps = common.plural(summary["steps"], "step")
  ran = (steps if not start else
         f"steps {start}-{summary['steps']} (resumed at {start})" if start < summary["steps"]
         else f"nothing to do: finished at {steps}")
  loss = summary.get("final_loss")
  lines = [f"{prog}: {ran}; final loss {loss:.4f}" if loss is not None else f"{prog}: {ran}",
           f"  time {provenance.format_duration(summary['wall_s'])}; checkpoints in "
           f"{os.path.join(workdir, 'checkpoints')}"]
  lines += retrieval_lines(summary.get("retrieval") or {})
  if summary.get("learning_curves"):
    lines.append(f"  loss curve: {summary['learning_curves']}")
  lines += [f"  summary: {os.path.join(workdir, SUMMARY_FILE)}",
            f"  next: cttp-eval --workdir {workdir}"]
  return "\n".join(lines)


def retrieval_lines(retrieval: dict) -> list[str]:
  """The summary's retrieval: 'query->gallery R@1 x%' of every ordered pair of the run's
  sensors (retrieval['pairs']), on one line for two sensors, one line per pair for more;
  for a summary without pairs, the retrieval evaluator's two directions on z."""
  title = "  cross-sensor retrieval on z (unseen grasps)"
  pairs = list(((retrieval.get("pairs") or {}).get("R@1") or {}).items())
  if not pairs:
    figures = ", ".join(f"{k} R@1 {100 * v['R@1']:.1f}%" for k, v in retrieval.get("z", {}).items()
                        if isinstance(v, dict) and "R@1" in v)
    return [f"{title}: {figures}"] if figures else []
  # pair_retrieval's order: each unordered pair's two directions together.
  rows = [", ".join(f"{pair} R@1 {100 * value:.1f}%" for pair, value in pairs[i:i + 2])
          for i in range(0, len(pairs), 2)]
  return [f"{title}: {rows[0]}"] if len(rows) == 1 else [f"{title}:"] + [f"    {r}" for r in rows]


def pair_retrieval(retrieval_z: dict, sensors) -> dict:
  """R@1 on z between every two of `sensors`, read from the retrieval evaluator's result on
  z (`retrieval_z`, which holds every ordered direction: computed once): {'sensors',
  'gallery_size', 'chance_R@1', 'R@1': {'query->gallery': fraction}}, each unordered pair's
  two directions together."""
  import itertools  # pylint: disable=g-import-not-at-top
  from data_prep import sensors as sensors_lib  # pylint: disable=g-import-not-at-top
  found = {}
  for a, b in itertools.combinations(sensors, 2):
    found[f"{a}->{b}"] = retrieval_z[sensors_lib.direction(a, b)]["R@1"]
    found[f"{b}->{a}"] = retrieval_z[sensors_lib.direction(b, a)]["R@1"]
  gallery = retrieval_z["gallery_size"] if found else None
  return {"sensors": list(sensors), "gallery_size": gallery,
          "chance_R@1": None if gallery is None else 1.0 / gallery, "R@1": found}


def _final_retrieval(config, workdir: str, summary: dict) -> None:
  """The retrieval evaluator on the last checkpoint (as evaluate.evaluate_checkpoint), and
  R@1 on z of every pair of the run's sensors (three sensors: the DIGIT's pairs too)."""
  from cttp_jax import inference  # pylint: disable=g-import-not-at-top
  from cttp_jax.data import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.evaluation import features as features_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.evaluation import registry  # pylint: disable=g-import-not-at-top
  encoder = inference.load_run(workdir)
  ds = dataset_lib.open_dataset(config.data.dir)
  evals = registry.select(config.evals, ["retrieval"])
  registry.check(evals)  # Before any embedding work.
  settings = evals.retrieval
  feats = features_lib.compute_features(encoder, ds, settings.split, config.eval_batch_size)
  checked = registry.evaluate_features({settings.split: feats}, evals)
  summary["retrieval"] = {"step": encoder.step, **checked["retrieval"],
                          "pairs": pair_retrieval(checked["retrieval"]["z"], list(feats))}


def _train(config, workdir: str) -> dict:
  from cttp_jax.training import cttp  # pylint: disable=g-import-not-at-top
  return cttp.train(config, workdir)


def main(argv=None) -> dict:
  """Trains (or resumes) the run; prints and returns its summary with the final retrieval."""
  return train_command(argv, PROG, __doc__, _train, after=_final_retrieval)


def run() -> None:
  runtime.setup()
  common.show_warnings_as(PROG)  # `cttp-...: warning: ...`, one line each.
  main(sys.argv[1:])


if __name__ == "__main__":
  run()
