r"""Peak memory of a train step with GradCache (cttp_jax/training/gradcache.py) against the plain step.

  nice -n 15 python benchmarks/gradcache_memory.py              # M = 256, 512, 1024; c = 128 (scan, unroll) and plain
  python benchmarks/gradcache_memory.py --batches 256,512 --chunks 64 --steps 2

Each (contrastive batch M, chunk c) runs in its own subprocess with the XLA
defaults of cttp-train (cttp_jax/runtime.py): the demo model (ResNet-18 width
16 at 32x32) is initialised, then compiles and runs `--steps` steps. Reports
the process's peak RSS, its RSS before the first step (parameters, optimiser
state, the batch and the runtime) and the median step time. Chunk 0 is the
plain step (BatchNorm over all M), for comparison. Prints one JSON line per
run, then a table. Not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_util  # pylint: disable=g-import-not-at-top
import train_step as train_step_bench  # pylint: disable=g-import-not-at-top
from cttp_jax import runtime  # pylint: disable=g-import-not-at-top


def current_rss_mb() -> float:
  with open("/proc/self/statm") as f:
    return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def worker(batch: int, chunk: int, steps: int, loop: str) -> dict:
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import sharding as sharding_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import state as state_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import step as step_lib  # pylint: disable=g-import-not-at-top
  spec = train_step_bench.model_spec("demo", None, batch)
  config = train_step_bench.jax_config(spec, {})
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, total_steps=1000)
  mesh = sharding_lib.make_mesh()
  state = jax.device_put(state_lib.init_state(model, tx, config),
                         jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))
  shape = (batch, spec["image"], spec["image"], 3)
  rng = np.random.default_rng(0)
  inputs = sharding_lib.shard_batch({s: rng.normal(size=shape).astype(np.float32)
                              for s in model.sensors}, mesh, model.sensors)
  step = step_lib.compile_step(model, tx, config.loss.name, mesh, chunk_size=chunk, chunk_loop=loop)
  planned = step.lower(state, inputs).compile().memory_analysis()
  before = current_rss_mb()
  holder = {"state": state}

  def one_step():
    holder["state"], metrics = step(holder["state"], inputs)
    return jax.block_until_ready(metrics)

  out = bench_util.time_steps(one_step, steps, warmup=0)
  return {"batch": batch, "chunk": chunk, "loop": loop if chunk else "-",
          "xla_temp_mb": planned.temp_size_in_bytes / 2**20, "loss": float(out["result"]["loss"]),
          "step_s": out["step_ms"] / 1e3, "compile_s": out["compile_s"],
          "rss_before_step_mb": before, "peak_rss_mb": bench_util.peak_rss_mb()}


def main(argv=None) -> list[dict]:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--batches", default="256,512,1024")
  parser.add_argument("--chunks", default="128,0", help="chunk sizes; 0 is the plain step")
  parser.add_argument("--steps", type=int, default=1, help="timed steps after the first")
  parser.add_argument("--loops", default="scan,unroll",
                      help="how the chunks run (config.train.chunk_loop)")
  parser.add_argument("--worker", nargs=2, type=int, help=argparse.SUPPRESS)
  parser.add_argument("--loop", default="auto", help=argparse.SUPPRESS)
  args = parser.parse_args(argv)
  if args.worker:
    print("RESULT " + json.dumps(worker(*args.worker, args.steps, args.loop)), flush=True)
    return []
  print(json.dumps({"machine": bench_util.machine_info(), "load_before": os.getloadavg()}))
  rows = []
  for batch in (int(b) for b in args.batches.split(",")):
    runs = [(int(c), loop) for c in args.chunks.split(",") for loop in
            (args.loops.split(",") if int(c) else ["auto"])]
    for chunk, loop in runs:
      cmd = [sys.executable, os.path.abspath(__file__), "--worker", str(batch), str(chunk),
             "--steps", str(args.steps), "--loop", loop]
      proc = subprocess.run(cmd, capture_output=True, text=True,
                            env=runtime.with_xla_defaults(dict(os.environ)))
      line = [l for l in proc.stdout.splitlines() if l.startswith("RESULT ")]
      if proc.returncode or not line:
        raise SystemExit(f"batch {batch} chunk {chunk} failed:\n{proc.stderr[-3000:]}")
      rows.append(json.loads(line[-1][len("RESULT "):]))
      print(json.dumps(rows[-1]), flush=True)
  print(f"{'M':>6} {'chunk':>6} {'loop':>7} {'XLA temp MB':>12} {'peak RSS MB':>12} "
        f"{'RSS before MB':>14} {'step s':>8}")
  for r in rows:
    print(f"{r['batch']:>6} {r['chunk'] or 'plain':>6} {r['loop']:>7} {r['xla_temp_mb']:>12.0f} "
          f"{r['peak_rss_mb']:>12.0f} {r['rss_before_step_mb']:>14.0f} {r['step_s']:>8.1f}")
  return rows


if __name__ == "__main__":
  main()
