r"""cttp-train: CTTP pretraining from a config file.

  cttp-train --config cttp_jax/configs/demo.py --data-dir DIR --workdir RUN \
      [--config.train.global_batch_size=128 ...]

Rerunning the same command on the same workdir resumes from its last
checkpoint. For several hosts, pass --multihost (or set the JAX_COORDINATOR_*
environment) on every host: jax.distributed.initialize() is called first.
"""

from __future__ import annotations

import json
import os

from absl import app
from absl import flags
from ml_collections import config_flags

_CONFIG = config_flags.DEFINE_config_file("config", None, "A cttp_jax/configs/*.py file.",
                                          lock_config=True)
_DATA_DIR = flags.DEFINE_string("data-dir", None, "Built dataset directory (TFDS).")
_WORKDIR = flags.DEFINE_string("workdir", None, "Run directory: checkpoints, logs, config.")
_MULTIHOST = flags.DEFINE_bool("multihost", False, "Call jax.distributed.initialize() first.")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv):
  del argv
  import jax  # pylint: disable=g-import-not-at-top
  if _MULTIHOST.value:
    jax.distributed.initialize()
  from cttp_jax import train  # pylint: disable=g-import-not-at-top
  from cttp_jax.evaluation import evaluate  # pylint: disable=g-import-not-at-top
  config = _CONFIG.value
  with config.unlocked():
    if _DATA_DIR.value:
      config.data.dir = os.path.abspath(_DATA_DIR.value)
  workdir = os.path.abspath(_WORKDIR.value)
  summary = train.train(config, workdir)
  del summary["state"]
  if jax.process_index() == 0:
    summary["retrieval"] = evaluate.evaluate_checkpoint(workdir, config, ["retrieval"])
    print(json.dumps(summary, indent=2))


def run():
  from cttp_jax import cpu_runtime  # pylint: disable=g-import-not-at-top
  cpu_runtime.reexec_with_fast_allocator()  # Before threads and JAX start; see its doc.
  app.run(main)


if __name__ == "__main__":
  run()
