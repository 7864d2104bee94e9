r"""Input-pipeline benchmark: batches/s of read + preprocess, against the step.

  python benchmarks/input_pipeline.py --data-dir /tmp/ds_demo
  python benchmarks/input_pipeline.py --data-dir /tmp/ds_demo --step-pairs-per-s 90

  python benchmarks/input_pipeline.py --data-dir DATA_LARGE --image 224 --batch 128 \
      --cache-dtypes float32,float16 --no-uncached        # the paper preset's input

Builds the training pipeline (cttp_jax.data.pipeline.train_dataset) at the
demo config's batch and image size (or --batch, --image), cache dtypes as
--cache-dtypes (the cache's bytes and the process's RSS growth are reported), with cache=True (preprocess once, then batches come from memory)
and cache=False (read + decode + preprocess every example every time), and
times --batches batches after the first. The first batch is reported apart:
with the cache it includes preprocessing the whole split. CPU time per batch
says what the pipeline takes from the cores the step also needs. With
--step-pairs-per-s (the train step's rate, e.g. from train_step.py) the
headroom is pipeline pairs/s divided by the step's.

The dataset: `cttp-data build synthetic --config demo --data-dir DIR`
(--build does it here if DIR has none).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time


def find_or_build(data_dir: str, build: bool) -> str:
  from cttp_jax.data import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  try:
    return dataset_lib.resolve_dataset_dir(data_dir)
  except (dataset_lib.DatasetError, FileNotFoundError, OSError):
    if not build:
      raise SystemExit(f"no built dataset under {data_dir}; run `cttp-data build synthetic "
                       f"--config demo --data-dir {data_dir}` or pass --build")
  subprocess.run([sys.executable, "-m", "data_prep.cli", "build", "synthetic", "--config", "demo",
                  "--data-dir", data_dir], check=True)
  return dataset_lib.resolve_dataset_dir(data_dir)


def rss_gb() -> float:
  with open("/proc/self/statm") as f:
    return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**30


def time_pipeline(directory: str, cache: bool, batches: int, batch_size: int,
                  image_size: int, threads: int, cache_dtype: str = "float32") -> dict:
  from cttp_jax.data import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.data import pipeline  # pylint: disable=g-import-not-at-top
  ds = dataset_lib.open_dataset(directory)
  config = pipeline.InputConfig(image_size=image_size, global_batch_size=batch_size,
                                cache=cache, num_threads=threads, cache_dtype=cache_dtype)
  rss_before = rss_gb()
  t0 = time.perf_counter()
  it = iter(pipeline.train_dataset(ds, "train", config, process_index=0, process_count=1))
  next(it)
  first_s = time.perf_counter() - t0
  wall, cpu = time.perf_counter(), time.process_time()
  for _ in range(batches):
    batch = next(it)
  wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
  shapes = {k: list(v.shape) for k, v in batch.items() if hasattr(v, "shape")}
  held = pipeline._cached_split(ds, "train", image_size, cache_dtype).nbytes if cache else 0  # pylint: disable=protected-access
  return {"cache": cache, "cache_dtype": cache_dtype if cache else "-",
          "cache_gb": held / 2**30, "rss_growth_gb": rss_gb() - rss_before,
          "first_batch_s": first_s, "batches_per_s": batches / wall,
          "pairs_per_s": batches * batch_size / wall, "cpu_ms_per_batch": 1e3 * cpu / batches,
          "shapes": shapes, "num_train": ds.num_examples("train")}


def main(argv=None) -> list[dict]:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--data-dir", default="/tmp/ds_demo")
  parser.add_argument("--build", action="store_true", help="build the demo dataset if missing")
  parser.add_argument("--batches", type=int, default=30)
  parser.add_argument("--batch", type=int, help="pairs per batch (default: the demo config's)")
  parser.add_argument("--image", type=int, help="image size (default: the demo config's)")
  parser.add_argument("--threads", type=int, default=2, help="grain read threads (config: 2)")
  parser.add_argument("--step-pairs-per-s", type=float, help="the train step's rate")
  parser.add_argument("--cache-dtypes", default="float32",
                      help="comma-separated cache dtypes to time (pipeline.CACHE_DTYPES)")
  parser.add_argument("--no-uncached", action="store_true", help="skip cache=False")
  args = parser.parse_args(argv)
  from cttp_jax.configs import demo  # pylint: disable=g-import-not-at-top
  config = demo.get_config()
  args.batch = args.batch or config.train.global_batch_size
  args.image = args.image or config.data.image_size
  directory = find_or_build(args.data_dir, args.build)
  rows = []
  settings = [(True, d) for d in args.cache_dtypes.split(",")]
  settings += [] if args.no_uncached else [(False, "float32")]
  for cache, dtype in settings:
    row = time_pipeline(directory, cache, args.batches, args.batch, args.image, args.threads,
                        dtype)
    if args.step_pairs_per_s:
      row["headroom_vs_step"] = row["pairs_per_s"] / args.step_pairs_per_s
    print(json.dumps(row), flush=True)
    rows.append(row)
  print(f"\ninput pipeline, {directory}: batch {args.batch} at {args.image}x{args.image}, "
        f"{args.threads} threads; load average {os.getloadavg()[0]:.2f}")
  print(f"{'cache':<7}{'dtype':<10}{'cache GB':>9}{'RSS +GB':>9}{'first s':>9}{'batches/s':>11}"
        f"{'pairs/s':>10}{'CPU ms/batch':>14}{'x step':>8}")
  for r in rows:
    head = f"{r['headroom_vs_step']:.1f}" if "headroom_vs_step" in r else "-"
    print(f"{str(r['cache']):<7}{r['cache_dtype']:<10}{r['cache_gb']:>9.2f}"
          f"{r['rss_growth_gb']:>9.2f}{r['first_batch_s']:>9.2f}{r['batches_per_s']:>11.1f}"
          f"{r['pairs_per_s']:>10.0f}{r['cpu_ms_per_batch']:>14.1f}{head:>8}")
  return rows


if __name__ == "__main__":
  main()
