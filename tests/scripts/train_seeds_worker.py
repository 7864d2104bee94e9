"""seeds_lib.train_seeds over tiny configs, for the kill-and-resume of
tests/cttp_jax/training/test_seeds_slow.py.

  python tests/scripts/train_seeds_worker.py DATA_DIR ROOT STEPS 42,43,44

Trains the seeds together into ROOT/seed<S>, a checkpoint every 10 steps.
"""

import os
import sys

from cttp_jax import runtime
from cttp_jax.configs import tiny
from cttp_jax.training import seeds as seeds_lib


def main(data_dir, root, steps, seeds):
  configs = []
  for seed in (int(s) for s in seeds.split(",")):
    config = tiny.get_config(f"seed={seed}")
    config.data.dir = data_dir
    config.train.num_examples = 16 * int(steps)
    config.train.checkpoint_every_steps = 10
    config.train.log_every_steps = 5
    configs.append(config)
  seeds_lib.train_seeds(configs, [os.path.join(root, f"seed{c.seed}") for c in configs])


if __name__ == "__main__":
  runtime.setup()
  main(*sys.argv[1:])
