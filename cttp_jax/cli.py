"""Console entry points of the experiment scripts (see pyproject.toml).

Each one re-executes itself with the fast CPU allocator first (cttp_jax/cpu_runtime.py),
before the experiment module and JAX are imported, as cttp-train does; their
`main(argv)` functions stay free of it, so tests call them in-process.
"""

from __future__ import annotations

import importlib
import sys

from cttp_jax import cpu_runtime


def _launch(module: str) -> None:
  cpu_runtime.reexec_with_fast_allocator()
  importlib.import_module(module).main(sys.argv[1:])


def evaluate() -> None:
  _launch("cttp_jax.eval_main")


def sweep() -> None:
  _launch("experiments.batch_size_sweep")


def baselines() -> None:
  _launch("experiments.baselines")
