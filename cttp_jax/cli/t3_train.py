r"""cttp-t3-train: T3 baseline pretraining from a config file (cttp_jax/t3_train.py).

  cttp-t3-train --config cttp_jax/configs/t3.py:size=demo,mode=mae \
      --data-dir DIR --workdir RUN [--config.train.num_steps=300 ...]

--config SPEC and --config.a.b=value work as for cttp-train. Rerunning the
same command on the same workdir resumes from its last checkpoint; a finished
run trains nothing more.
"""

from __future__ import annotations

import json
import os
import sys

from cttp_jax import runtime
from cttp_jax.cli import common
from cttp_jax.cli import train as train_cli
from cttp_jax.configs import loader

PROG = "cttp-t3-train"


def main(argv=None) -> dict:
  args, overrides = train_cli.parse_args(argv, PROG, __doc__)
  with common.exit_on_user_error(PROG):
    config = loader.load_config(args.config, overrides)
    import jax  # pylint: disable=g-import-not-at-top
    if args.multihost:
      jax.distributed.initialize()
    from cttp_jax import t3_train  # pylint: disable=g-import-not-at-top
    if args.data_dir:
      config.data.dir = os.path.abspath(args.data_dir)
    summary = t3_train.train(config, os.path.abspath(args.workdir))
    del summary["state"]
    print(json.dumps(summary, indent=2))
  return summary


def run() -> None:
  runtime.setup()
  main(sys.argv[1:])


if __name__ == "__main__":
  run()
