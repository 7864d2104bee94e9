r"""Disk size and build time of a synthetic_touch config, from a sample scaled up.

  python benchmarks/dataset_size.py --config full --sample 48     # the paper-scale dataset
  python benchmarks/dataset_size.py --config large --sample 48 --built DIR   # check the method

Renders --sample examples of the config (spread over tools, fingers and
grasps) exactly as the builder does (data_prep/synthetic_examples.py), encodes
and serialises each with the builder's own features (PNG GelSlim frames,
float32 Bubble depths), and scales the mean bytes and seconds per example to
the config's whole dataset (12 tools x grasps x 2 fingers). Rendering is timed
in one process; the builder renders with one process per core, so the build
time is given per core and for this machine's cores. --built DIR compares the
estimate with a dataset already built at DIR (its dataset_info.json byte
counts). Not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from data_prep import records  # pylint: disable=g-import-not-at-top
from data_prep import synthetic_examples  # pylint: disable=g-import-not-at-top
from data_prep.builders.synthetic_touch import synthetic_touch_dataset_builder as builder_lib  # pylint: disable=g-import-not-at-top
from data_prep.simulator import presets  # pylint: disable=g-import-not-at-top
from data_prep.simulator import tools as tools_lib  # pylint: disable=g-import-not-at-top


def sample_items(num_grasps: int, sample: int, seed: int = 0) -> list[tuple[str, str, int]]:
  rng = np.random.default_rng(seed)
  tools = tools_lib.TOOL_NAMES
  return [(tools[i % len(tools)], records.FINGER_NAMES[i % 2], int(rng.integers(num_grasps)))
          for i in range(sample)]


def built_bytes(directory: str) -> tuple[int, int]:
  """(bytes, examples) over every split of a built dataset's dataset_info.json."""
  with open(os.path.join(directory, "dataset_info.json")) as f:
    info = json.load(f)
  total = sum(int(s.get("numBytes", 0)) for s in info["splits"])
  count = sum(sum(int(n) for n in s.get("shardLengths", [])) for s in info["splits"])
  return total, count


def measure(config: str, sample: int) -> dict:
  sim = presets.get_preset(config)
  with tempfile.TemporaryDirectory() as tmp:
    features = builder_lib.Builder(config=config, data_dir=tmp).info.features
  items = sample_items(sim.num_grasps, sample)
  render_s, sizes = 0.0, []
  for item in items:
    t = time.perf_counter()
    _, example = synthetic_examples.make_synthetic_example(config, item)
    render_s += time.perf_counter() - t
    sizes.append(len(features.serialize_example(example)))
  examples = len(tools_lib.TOOL_NAMES) * sim.num_grasps * len(records.FINGER_NAMES)
  per_example = float(np.mean(sizes))
  cores = os.cpu_count() or 1
  return {"config": config, "sample": sample, "examples": examples,
          "bubble_shape": list(sim.bubble.grid.shape), "gelslim_shape": list(sim.gelslim.grid.shape),
          "bytes_per_example": round(per_example), "bytes_per_example_sd": round(float(np.std(sizes))),
          "estimated_gb": round(per_example * examples / 1e9, 2),
          "render_s_per_example": round(render_s / sample, 4),
          "build_core_hours": round(render_s / sample * examples / 3600, 2),
          "build_hours_this_machine": round(render_s / sample * examples / 3600 / cores, 2),
          "cores": cores}


def main(argv=None) -> dict:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--config", default="full")
  parser.add_argument("--sample", type=int, default=48)
  parser.add_argument("--built", help="a built dataset of --config to compare the estimate with")
  args = parser.parse_args(argv)
  out = measure(args.config, args.sample)
  if args.built:
    total, count = built_bytes(args.built)
    out.update(built_gb=round(total / 1e9, 3), built_examples=count,
               estimate_over_built=round(out["bytes_per_example"] * count / total, 3))
  print(json.dumps(out, indent=1))
  return out


if __name__ == "__main__":
  main()
