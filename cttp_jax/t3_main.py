r"""T3 baseline pretraining from a config file (the CLI of `cttp_jax/t3_train.py`).

  python -m cttp_jax.t3_main --config cttp_jax/configs/t3.py:size=demo,mode=mae \
      --data-dir DIR --workdir RUN [--config.train.num_steps=300 ...]

Rerunning the same command on the same workdir resumes from its last
checkpoint; a finished run trains nothing more.
"""

from __future__ import annotations

import json
import os

from absl import app
from absl import flags
from ml_collections import config_flags

_CONFIG = config_flags.DEFINE_config_file("config", None, "cttp_jax/configs/t3.py[:args].",
                                          lock_config=True)
_DATA_DIR = flags.DEFINE_string("data-dir", None, "Built dataset directory (TFDS).")
_WORKDIR = flags.DEFINE_string("workdir", None, "Run directory: checkpoints, logs, config.")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv):
  del argv
  from cttp_jax import t3_train  # pylint: disable=g-import-not-at-top
  config = _CONFIG.value
  with config.unlocked():
    if _DATA_DIR.value:
      config.data.dir = os.path.abspath(_DATA_DIR.value)
  summary = t3_train.train(config, os.path.abspath(_WORKDIR.value))
  del summary["state"]
  print(json.dumps(summary, indent=2))


def run():
  from cttp_jax import cpu_runtime  # pylint: disable=g-import-not-at-top
  cpu_runtime.reexec_with_fast_allocator()  # Before threads and JAX start; see its doc.
  app.run(main)


if __name__ == "__main__":
  run()
