r"""cttp-eval: the paper's evaluation of a trained CTTP run.

  cttp-eval --workdir RUN [--data-dir DIR] [--out RUN/eval] [--refresh-features]

Writes RUN/eval/results.json, paper-format tables (classification.md/.tex,
pose_unseen_grasps.md/.tex, pose_unseen_tools.md/.tex), a t-SNE PNG, and the
cached features (RUN/eval/features/<split>.npz) the notebook reads.
Evaluation settings come from the run's config (`eval` section).
"""

from __future__ import annotations

import argparse
import os
import sys


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(prog="cttp-eval", description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--workdir", required=True, help="a cttp-train run directory")
  parser.add_argument("--data-dir", help="dataset directory (default: the run's)")
  parser.add_argument("--out", help="output directory (default: WORKDIR/eval)")
  parser.add_argument("--step", type=int, help="checkpoint step (default: the latest)")
  parser.add_argument("--refresh-features", action="store_true",
                      help="recompute cached features even if present")
  args = parser.parse_args(argv)
  from cttp_jax import inference  # pylint: disable=g-import-not-at-top
  from cttp_jax.data import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.evaluation import evaluate  # pylint: disable=g-import-not-at-top
  try:
    encoder = inference.load_run(args.workdir, args.step)
  except FileNotFoundError as e:
    raise SystemExit(f"cttp-eval: error: {e}") from None
  ds = dataset_lib.open_dataset(args.data_dir or encoder.config.data.dir)
  out = args.out or os.path.join(args.workdir, "eval")
  results = evaluate.evaluate_encoder(encoder, ds, out, encoder.config.eval,
                                      refresh=args.refresh_features)
  paths = evaluate.write_report({"CTTP": results}, out)
  print(evaluate.summary_line(results))
  print(f"Wrote {os.path.join(out, 'results.json')}, {', '.join(sorted(paths))} and "
        f"{results.get('tsne_png')}")


if __name__ == "__main__":
  main(sys.argv[1:])
