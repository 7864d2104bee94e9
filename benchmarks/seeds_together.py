r"""Seeds trained together against the same seeds trained one after the other.

  python benchmarks/seeds_together.py                       # demo and reference, S = 1, 3, 5
  python benchmarks/seeds_together.py --quick               # 3 timed steps, 1 round
  python benchmarks/seeds_together.py --presets demo --seeds 1,3 --steps 10

For each preset's model (cttp_jax/configs/<preset>.py: its encoder, image
size and batch) and each S, times the CTTP step of S seeds as one program
(seeds_lib.jit_seeds_step: jax.vmap over the stacked train states, one
batch per seed) and the lone step (step_lib.compile_step) that S sequential
runs take S times, in the same process, alternating over --repeats rounds so
load hits both alike. Inputs are synthetic normal images at the model's
size (the step's cost does not depend on their values). Prints a table:
per-step milliseconds, pairs/s over all seeds, pairs/s per seed, compile
seconds, and the ratio of the together program's throughput to the
sequential runs' (> 1: together wins). Not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_util  # pylint: disable=g-import-not-at-top
from cttp_jax import runtime  # pylint: disable=g-import-not-at-top


def _program(preset: str, num_seeds: int):
  """(step closure that blocks, pairs per call) of `num_seeds` seeds of the
  preset's model; num_seeds 0 is the lone step."""
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from cttp_jax.configs import loader  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import config_checks  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import seeds as seeds_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import sharding as sharding_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import state as state_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import step as step_lib  # pylint: disable=g-import-not-at-top

  config = loader.load_config(loader.config_path(preset))
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, total_steps=1000)
  step = step_lib.make_step(model, tx, config.loss.name, **config_checks.step_options(config))
  mesh = sharding_lib.make_mesh()
  size, batch = config.data.image_size, config.train.global_batch_size
  rng = np.random.default_rng(0)
  images = lambda: rng.normal(size=(batch, size, size, 3)).astype(np.float32)
  seeds = [config.seed + i for i in range(max(num_seeds, 1))]
  states = []
  for seed in seeds:
    config.seed = seed
    states.append(state_lib.init_state(model, tx, config))
  if num_seeds == 0:
    holder = [jax.device_put(states[0], jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))]
    fn = sharding_lib.jit_step(step, mesh)
    data = sharding_lib.shard_batch({s: images() for s in model.sensors}, mesh, model.sensors)
    call = lambda: fn(holder[0], data)
    pairs = batch
  else:
    holder = [seeds_lib.stack_states(states, mesh)]
    fn = seeds_lib.jit_seeds_step(step, mesh)
    data = seeds_lib.shard_seed_batches(
        [{s: images() for s in model.sensors} for _ in seeds], mesh, model.sensors)
    active = np.ones(num_seeds, bool)
    call = lambda: fn(holder[0], data, active)
    pairs = batch * num_seeds

  def run():
    holder[0], metrics = call()
    return jax.block_until_ready(metrics)["loss"]

  return run, pairs


def measure(preset: str, num_seeds: int, steps: int, warmup: int) -> dict:
  run, pairs = _program(preset, num_seeds)
  timed = bench_util.time_steps(run, steps, warmup)
  timed.pop("result")
  return dict(timed, pairs=pairs, pairs_per_s=pairs / (timed["step_ms"] / 1e3))


def table(results: dict, seeds_list) -> str:
  """Medians over rounds: the lone step (S sequential runs take it S times) and each S."""
  lines = [f"{'preset':>10} {'S':>3} {'mode':>10} {'step_ms':>9} {'pairs/s':>9} "
           f"{'per seed':>9} {'compile_s':>9} {'ratio':>6}"]
  for preset, by_s in results.items():
    med = lambda runs, k: statistics.median(r[k] for r in runs)
    lone_ms, lone_compile = med(by_s[0], "step_ms"), med(by_s[0], "compile_s")
    batch = by_s[0][0]["pairs"]
    for s in seeds_list:
      seq_ms = s * lone_ms
      lines.append(f"{preset:>10} {s:>3} {'sequential':>10} {seq_ms:9.1f} "
                   f"{s * batch / seq_ms * 1e3:9.0f} {batch / seq_ms * 1e3:9.0f} "
                   f"{s * lone_compile:9.1f} {1.0:6.2f}")
      if s in by_s:
        ms = med(by_s[s], "step_ms")
        lines.append(f"{preset:>10} {s:>3} {'together':>10} {ms:9.1f} {s * batch / ms * 1e3:9.0f} "
                     f"{batch / ms * 1e3:9.0f} {med(by_s[s], 'compile_s'):9.1f} "
                     f"{seq_ms / ms:6.2f}")
  return "\n".join(lines)


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--presets", default="demo,reference")
  parser.add_argument("--seeds", default="1,3,5", help="values of S")
  parser.add_argument("--steps", type=int, default=20, help="timed steps per measurement")
  parser.add_argument("--warmup", type=int, default=3)
  parser.add_argument("--repeats", type=int, default=3, help="rounds, alternating the modes")
  parser.add_argument("--quick", action="store_true", help="3 timed steps, 1 warmup, 1 round")
  args = parser.parse_args(argv)
  if args.quick:
    args.steps, args.warmup, args.repeats = 3, 1, 1
  seeds_list = [int(s) for s in args.seeds.split(",")]
  results = {}
  for _ in range(args.repeats):
    for preset in args.presets.split(","):
      by_s = results.setdefault(preset, {})
      # 0: the lone step; S = 1 together is the vmapped program of one seed.
      for s in [0] + seeds_list:
        out = measure(preset, s, args.steps, args.warmup)
        by_s.setdefault(s, []).append(out)
        print(json.dumps({"preset": preset, "seeds": s, **out}), flush=True)
  print(json.dumps({"machine": bench_util.machine_info()}))
  print(f"S sequential runs take the lone step S times (S x its step_ms); ratio = sequential "
        f"step_ms / together step_ms. Medians of {args.repeats} round(s) of {args.steps} steps.")
  print(table(results, seeds_list))


if __name__ == "__main__":
  runtime.setup()
  main()
