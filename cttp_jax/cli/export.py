r"""cttp-export: a trained run's encoder and projection head for PyTorch.

  cttp-export --run RUN --format torch --out encoder.pt
  cttp-export --run RUN --format safetensors --out encoder.safetensors [--step N]
      [--bn-stats shared|per_sensor|recalibrated [--data-dir DIR]] [--overwrite]

Writes the weights in torchvision's resnet18/resnet50 state-dict layout (one
state dict per sensor where the run keeps per-sensor BatchNorm statistics)
and, beside them, a JSON (encoder.json) with the preprocessing, the
BatchNorm statistics mode and the run's identity. The format is
cttp_jax/models/export.py's; cttp_jax/models/torch_resnet.py loads it
without JAX; docs/using_outside.md has the PyTorch snippet.
"""

from __future__ import annotations

import sys

from cttp_jax import runtime
from cttp_jax.cli import common

PROG = "cttp-export"


def main(argv=None) -> dict:
  """Exports the run; returns the JSON written beside the weights."""
  parser = common.ArgumentParser(PROG, __doc__)
  parser.add_argument("--run", required=True, help="a cttp-train run directory")
  parser.add_argument("--format", default="torch", choices=("torch", "safetensors"))
  parser.add_argument("--out", required=True, metavar="FILE", help=".pt or .safetensors file")
  parser.add_argument("--step", type=int, help="checkpoint step (default: the latest)")
  parser.add_argument("--bn-stats", help="BatchNorm statistics to export instead of the run's "
                      "own: shared, per_sensor or recalibrated (cttp_jax/evaluation/bn_stats.py)")
  parser.add_argument("--data-dir", help="dataset for --bn-stats recalibrated (default: the run's)")
  parser.add_argument("--overwrite", action="store_true")
  args = parser.parse_args(argv)
  from cttp_jax import inference  # pylint: disable=g-import-not-at-top
  from cttp_jax.models import export as export_lib  # pylint: disable=g-import-not-at-top
  with common.exit_on_user_error(PROG, args.debug):
    encoder = inference.load_run(args.run, args.step)
    preprocessing = inference.run_preprocessing(args.run, encoder.config)
    if args.bn_stats:
      from cttp_jax.data import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
      from cttp_jax.evaluation import bn_stats  # pylint: disable=g-import-not-at-top
      ds = (dataset_lib.open_dataset(args.data_dir or encoder.config.data.dir)
            if args.bn_stats == "recalibrated" else None)
      encoder = bn_stats.with_bn_stats(encoder, args.bn_stats, ds)
    meta = export_lib.export(encoder, preprocessing, args.out, args.format, args.overwrite)
  arch = meta["architecture"]
  target = arch["torchvision_builder"] or "cttp_jax.models.torch_resnet.ResNet (not a torchvision shape)"
  print(f"Wrote {args.out} and {export_lib.json_path(args.out)}: {arch['name']} at step "
        f"{encoder.step}, BatchNorm statistics {meta['bn_statistics']['mode']} "
        f"({meta['bn_statistics']['state_dicts']} state dicts); loads into {target}",
        file=sys.stderr)
  return meta


def run() -> None:
  runtime.setup()
  common.show_warnings_as(PROG)  # `cttp-...: warning: ...`, one line each.
  main(sys.argv[1:])


if __name__ == "__main__":
  run()
