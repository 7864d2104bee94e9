r"""cttp-t3-train: T3 baseline pretraining from a config file (cttp_jax/training/t3.py).

  cttp-t3-train --config cttp_jax/configs/t3.py:size=demo,mode=mae \
      --data-dir DIR --workdir RUN [--config.train.num_steps=300 ...]

--config SPEC and --config.a.b=value work as for cttp-train. Rerunning the
same command on the same workdir resumes from its last checkpoint; a finished
run trains nothing more. `cttp-eval --workdir RUN` then evaluates its backbone
(config.evals: those of the CTTP config of its size).
"""

from __future__ import annotations

import sys

from cttp_jax import runtime
from cttp_jax.cli import common
from cttp_jax.cli import train as train_cli

PROG = "cttp-t3-train"


def _train(config, workdir: str) -> dict:
  from cttp_jax.training import t3  # pylint: disable=g-import-not-at-top
  return t3.train(config, workdir)


def main(argv=None) -> dict:
  """Trains (or resumes) the T3 run; prints and returns its summary."""
  return train_cli.train_command(argv, PROG, __doc__, _train, kind="t3")


def run() -> None:
  runtime.setup()
  common.show_warnings_as(PROG)  # `cttp-t3-train: warning: ...`, one line each.
  main(sys.argv[1:])


if __name__ == "__main__":
  run()
