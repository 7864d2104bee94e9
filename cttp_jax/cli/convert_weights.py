r"""cttp-convert-weights: ImageNet ResNet-50 weights -> a cttp_jax orbax checkpoint.

  cttp-convert-weights --source keras --in resnet50_notop.h5 --out weights/keras
  cttp-convert-weights --source torchvision --in resnet50.pth --out weights/tv

Reads Keras .h5/.keras files or a torchvision .pth state dict; the conversion
itself is cttp_jax/models/convert.py.
"""

from __future__ import annotations

import sys

from cttp_jax import runtime
from cttp_jax.cli import common

PROG = "cttp-convert-weights"


def main(argv=None) -> dict:
  """Converts one weights file; returns the metadata written beside the weights."""
  from cttp_jax.models import convert  # pylint: disable=g-import-not-at-top
  parser = common.ArgumentParser(PROG, __doc__)
  parser.add_argument("--source", required=True, choices=convert.SOURCES)
  parser.add_argument("--in", dest="in_path", required=True, metavar="FILE")
  parser.add_argument("--out", required=True, metavar="DIR")
  parser.add_argument("--keep-bgr", action="store_true",
                      help="keras only: keep BGR input instead of folding the flip into the stem")
  parser.add_argument("--overwrite", action="store_true")
  args = parser.parse_args(argv)
  try:
    meta = convert.convert(args.source, args.in_path, args.out, bgr_to_rgb=not args.keep_bgr,
                           overwrite=args.overwrite)
  except (convert.ConversionError, FileNotFoundError, FileExistsError, PermissionError) as e:
    if args.debug:
      raise
    common.fail(PROG, e)
  norm = {k: v for k, v in meta["input_normalisation"].items() if k != "formula"}
  print(f"Wrote {args.out}: {meta['architecture']} {meta['model_kwargs']}, input {norm}",
        file=sys.stderr)
  return meta


def run() -> None:
  runtime.setup()
  common.show_warnings_as(PROG)  # `cttp-...: warning: ...`, one line each.
  main(sys.argv[1:])


if __name__ == "__main__":
  run()
