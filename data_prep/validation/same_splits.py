r"""Whether two built datasets hold the same examples in the splits they share: every row,
every decoded field, in order. For a dataset config that claims another's splits bit for
bit (`xlarge_tools` and `xlarge`: data_prep/simulator/presets.py WITH_EXTRA_TOOLS).

  python -m data_prep.validation.same_splits DATA/synthetic_touch/xlarge/2.0.0 \
      DATA/synthetic_touch/xlarge_tools/2.0.0 [--splits unseen_grasps_val,unseen_tools_val]

Prints one line per split and exits 1 at the first split that differs (naming the row and
field). The shards' bytes need not match (the writer's file layout may differ); the rows do.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Mapping

import numpy as np
import tensorflow_datasets as tfds
from tqdm import tqdm


def flat_fields(example: Mapping[str, Any], prefix: str = "") -> dict[str, np.ndarray]:
  """{'a/b': array} of a decoded example's nested fields."""
  out = {}
  for key, value in example.items():
    if isinstance(value, Mapping):
      out.update(flat_fields(value, f"{prefix}{key}/"))
    else:
      out[f"{prefix}{key}"] = np.asarray(value)
  return out


def first_difference(a, b, split: str) -> str | None:
  """Where random-access sources `a` and `b` of one split first differ, or None."""
  if len(a) != len(b):
    return f"{split}: {len(a)} rows against {len(b)}"
  for i in tqdm(range(len(a)), desc=split, leave=False):
    x, y = flat_fields(a[i]), flat_fields(b[i])
    if x.keys() != y.keys():
      return f"{split} row {i}: fields {sorted(x)} against {sorted(y)}"
    for key, value in x.items():
      if value.shape != y[key].shape or not np.array_equal(value, y[key]):
        return f"{split} row {i}: field {key!r} differs"
  return None


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("first", help="a built dataset's directory")
  parser.add_argument("second", help="another built dataset's directory")
  parser.add_argument("--splits", help="comma-separated splits (default: every split both hold)")
  args = parser.parse_args(argv)
  a, b = (tfds.builder_from_directory(d) for d in (args.first, args.second))
  shared = [s for s in a.info.splits if s in b.info.splits]
  splits = args.splits.split(",") if args.splits else shared
  missing = [s for s in splits if s not in shared]
  if missing:
    parser.error(f"--splits: {', '.join(missing)} not in both datasets (both hold: "
                 f"{', '.join(shared)})")
  for split in splits:
    found = first_difference(a.as_data_source(split=split), b.as_data_source(split=split), split)
    if found:
      print(f"DIFFERENT {found}")
      return 1
    print(f"same      {split}: {a.info.splits[split].num_examples} rows, every field", flush=True)
  return 0


if __name__ == "__main__":
  sys.exit(main())
