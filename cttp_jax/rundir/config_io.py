"""A run's config on disk (`config.json`) and the plain dict every comparison of configs uses.

`config_to_dict` is the one JSON normalisation of a config (tuples become lists):
checkpoints save it, resumption and the seeds' check compare it, compiled
steps are cached by it. `write_config` / `read_config` are the run directory's
config.json.
"""

from __future__ import annotations

import json
import os
from typing import Any

import ml_collections

from cttp_jax.rundir import io_util

CONFIG_FILE = "config.json"


def config_to_dict(config: ml_collections.ConfigDict) -> dict[str, Any]:
  """A JSON-normalised plain dict (tuples become lists), for saving and comparing."""
  return json.loads(config.to_json_best_effort(sort_keys=True))


def write_config(workdir: str, config: ml_collections.ConfigDict) -> None:
  """Writes `config` as the run's config.json (atomically)."""
  io_util.write_json_atomic(os.path.join(workdir, CONFIG_FILE), config_to_dict(config))


def read_config(workdir: str) -> ml_collections.ConfigDict:
  """The config a run in `workdir` was started with (its config.json)."""
  path = os.path.join(workdir, CONFIG_FILE)
  if not os.path.exists(path):
    raise FileNotFoundError(f"{workdir}: not a training run (no {CONFIG_FILE})")
  with open(path) as f:
    return ml_collections.ConfigDict(json.load(f))
