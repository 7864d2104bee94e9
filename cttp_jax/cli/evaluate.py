r"""cttp-eval: the paper's evaluation of a trained CTTP run (or of a T3 run's backbone).

  cttp-eval --workdir RUN [--data-dir DIR] [--out RUN/eval] [--refresh-features]
      [--evals linear_probe,alignment]

Runs the evaluators of the run's config.evals (all, or those named by
--evals; cttp_jax/evaluation/evaluators/) and writes RUN/eval/results.json,
paper-format tables (classification.md/.tex, pose_unseen_grasps.md/.tex,
pose_unseen_tools.md/.tex) where their results were computed, a t-SNE PNG, and
the cached features (RUN/eval/features/<split>.npz) the notebook reads.
results.json records the dataset evaluated (directory, name, version,
fingerprint) and the checkpoint step; a --data-dir other than the run's
training dataset is allowed, with a warning.
"""

from __future__ import annotations

import glob
import os
import sys

from cttp_jax import runtime
from cttp_jax.cli import common

PROG = "cttp-eval"


def main(argv=None) -> dict:
  """Evaluates the run; prints a summary line and returns the results."""
  parser = common.ArgumentParser(PROG, __doc__)
  parser.add_argument("--workdir", required=True,
                      help="a cttp-train (or cttp-t3-train) run directory")
  parser.add_argument("--data-dir", help="dataset directory (default: the run's)")
  parser.add_argument("--out", help="output directory (default: WORKDIR/eval, or "
                      "WORKDIR/eval_val with --heldout val)")
  parser.add_argument("--heldout", choices=("test", "val"), default="test",
                      help="held-out data: the test splits (final figures, default) or "
                           "validation data only, to choose settings on (unseen_grasps_val; "
                           "unseen tools: the two halves of unseen_tools_val's grasps)")
  parser.add_argument("--step", type=int, help="checkpoint step (default: the latest)")
  parser.add_argument("--evals", help="comma-separated evaluators of the run's config.evals "
                      "(default: all of them)")
  parser.add_argument("--bn-stats", default="shared",
                      help="comma-separated BatchNorm statistics modes to evaluate beside the "
                           "run's own: shared, per_sensor, recalibrated (default: shared; '' "
                           "for none); see cttp_jax/evaluation/bn_stats.py")
  parser.add_argument("--refresh-features", action="store_true",
                      help="recompute cached features even if present")
  args = parser.parse_args(argv)
  from cttp_jax.data import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.evaluation import bn_stats  # pylint: disable=g-import-not-at-top
  from cttp_jax.evaluation import evaluate  # pylint: disable=g-import-not-at-top
  from cttp_jax.evaluation import registry  # pylint: disable=g-import-not-at-top
  with common.exit_on_user_error(PROG, args.debug):
    encoder, config, name = load_encoder(args.workdir, args.step)
    if "evals" not in config:
      raise ValueError(f"{args.workdir} was trained before config.evals existed; retrain it "
                       "with a current config")
    names = args.evals.split(",") if args.evals else list(config.evals)
    if args.heldout != "test":  # The paper's protocol is defined on the test splits only.
      names = [n for n in names if n != "paper_probe"]
    evals = registry.select(config.evals, names)
    registry.check(evals)
    ds = dataset_lib.open_dataset(args.data_dir or config.data.dir)
    _warn_if_other_dataset(ds, config.data.dir)
    out = args.out or os.path.join(args.workdir, "eval" if args.heldout == "test" else "eval_val")
    modes = [m for m in args.bn_stats.split(",") if m]
    unknown = sorted(set(modes) - set(bn_stats.MODES))
    if unknown:
      raise ValueError(f"--bn-stats: unknown mode(s) {', '.join(unknown)}; expected "
                       f"{', '.join(bn_stats.MODES)}")
    variants = evaluate.evaluate_bn_modes(encoder, ds, out, evals, modes, name=name,
                                          batch_size=config.get("eval_batch_size", 128),
                                          refresh=args.refresh_features, heldout=args.heldout)
    paths = evaluate.write_report(variants, out)
  for key, results in variants.items():
    print(f"{key}: {evaluate.summary_line(results)}")
  written = [os.path.join(out, "results.json"), *sorted(paths)]
  written += [r["tsne_png"] for r in variants.values() if "tsne_png" in r]
  # The sensor_pairs evaluator's heat maps and tables, in the run's mode and the others'.
  written += sorted(glob.glob(os.path.join(out, "sensor_pairs_*")) +
                    glob.glob(os.path.join(out, "bn_*", "sensor_pairs_*")))
  print(f"Wrote {', '.join(written)}")
  return variants


# The baselines' names of the T3 modes (experiments/baselines/run.py).
T3_NAMES = {"mae": "T3 PT", "class": "T3 Class PT", "pose": "T3 Pose PT"}


def load_encoder(workdir: str, step: int | None = None):
  """(encoder, its run's config, method name) of a cttp-train run (inference.load_run) or
  of a cttp-t3-train run (its backbone: h = z = the cls feature, no BatchNorm)."""
  from cttp_jax import inference  # pylint: disable=g-import-not-at-top
  from cttp_jax.rundir import config_io  # pylint: disable=g-import-not-at-top
  if "pretraining" not in config_io.read_config(workdir):
    encoder = inference.load_run(workdir, step)
    return encoder, encoder.config, "CTTP"
  from cttp_jax.evaluation import encoders  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import t3  # pylint: disable=g-import-not-at-top
  params, config, step = t3.load_backbone(workdir, step)
  mode = config.pretraining.mode
  model = dict(config.model.to_dict(), image_size=config.data.image_size)
  ident = {"steps": step, "seed": config.seed, "batch_size": config.train.global_batch_size,
           "workdir": os.path.abspath(workdir)}
  return encoders.t3(params, model, mode, ident), config, T3_NAMES.get(mode, f"T3 {mode}")


def _warn_if_other_dataset(ds, trained_on: str) -> None:
  from cttp_jax.data import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  try:
    same = dataset_lib.resolve_dataset_dir(trained_on) == ds.directory
  except dataset_lib.DatasetError:  # The training data has moved or gone.
    same = False
  if not same:
    common.warn(PROG, f"evaluating on {ds.directory} ({ds.info.name} {ds.info.version}), not "
                f"the dataset the run was trained on ({trained_on}); results.json records "
                "which one was evaluated")


def run() -> None:
  runtime.setup()
  common.show_warnings_as(PROG)  # `cttp-...: warning: ...`, one line each.
  main(sys.argv[1:])


if __name__ == "__main__":
  run()
