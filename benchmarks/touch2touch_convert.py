"""Conversion speed of the touch2touch builder on full-resolution raw files.

  python benchmarks/touch2touch_convert.py --tools 3 --grasps 24 --workers 1

Writes simulated grasps in the real .pt layout (140x175 Bubble, 320x427
GelSlim, GelSlim stored as float32 0..255) to a temporary folder, then times
  1. convert: load + validate + PNG-encode each pair, in this process;
  2. build:   the whole TFDS build (also writing array_record and metadata).
A *pair* is one finger's (Bubble, GelSlim) example, so a grasp gives two.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

from data_prep import records
from data_prep import touch2touch_layout as layout
from data_prep.simulator import presets
from data_prep.simulator import simulate


def write_tree(root: str, tools: list[str], grasps: int) -> None:
  config = presets.get_preset("full")
  layout.write_raw_tree(
      (layout.RawGrasp(tool, *simulate.simulate_grasp(config, tool, g), index=g)
       for tool in tools for g in range(grasps)), root)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--tools", type=int, default=3, help="number of tools (from the known 12)")
  parser.add_argument("--grasps", type=int, default=24, help="grasps per tool")
  parser.add_argument("--workers", type=int, default=1, help="build processes")
  args = parser.parse_args()
  import cv2  # pylint: disable=g-import-not-at-top
  import torch  # pylint: disable=g-import-not-at-top
  cv2.setNumThreads(1)  # Per-core figures.
  torch.set_num_threads(1)
  from data_prep.builders.touch2touch import touch2touch_dataset_builder as builder_lib  # pylint: disable=g-import-not-at-top
  import tensorflow_datasets as tfds  # pylint: disable=g-import-not-at-top

  tools = list(layout.KNOWN_TOOLS[:args.tools])
  with tempfile.TemporaryDirectory() as tmp:
    raw = os.path.join(tmp, "raw")
    write_tree(raw, tools, args.grasps)
    pairs = layout.discover(raw).pairs
    spec = records.RecordSpec()
    layout.convert_pair(spec, pairs[0])  # Warm caches.
    start, start_cpu = time.perf_counter(), time.process_time()
    num = sum(len(layout.convert_pair(spec, p)[0]) for p in pairs)
    convert_s, convert_cpu = time.perf_counter() - start, time.process_time() - start_cpu

    builder = builder_lib.Builder(data_dir=os.path.join(tmp, "tfds"), num_workers=args.workers)
    start, start_cpu = time.perf_counter(), time.process_time()
    builder.download_and_prepare(download_config=tfds.download.DownloadConfig(manual_dir=raw))
    build_s, build_cpu = time.perf_counter() - start, time.process_time() - start_cpu
    built = sum(s.num_examples for s in builder.info.splits.values())

  print(f"{len(tools)} tools x {args.grasps} grasps at full resolution "
        f"({len(pairs)} grasps, {num} pairs)")
  print(f"convert (load + validate + PNG, 1 process): {num / convert_s:.0f} pairs/s wall, "
        f"{num / convert_cpu:.0f} pairs/s per core (CPU time)")
  cpu_note = (f", {built / build_cpu:.0f} pairs/s per core (CPU time)" if args.workers == 1
              else "")  # With a pool the work is in the children.
  print(f"build (whole TFDS build, {args.workers} worker(s)): {built / build_s:.0f} pairs/s wall"
        f"{cpu_note} ({built} pairs in {build_s:.1f} s)")


if __name__ == "__main__":
  main()
