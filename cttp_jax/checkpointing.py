"""Orbax checkpoints of a run: train state, grain iterator state and config.

Orbax writes each checkpoint to a temporary directory and renames it when
complete, so a run killed mid-save leaves only whole checkpoints behind.
"""

from __future__ import annotations

import os
from typing import Any

import grain
import ml_collections
import orbax.checkpoint as ocp

from cttp_jax import metrics_writer

ITEMS = ("state", "data", "config")
# Config sections of evaluation only: they change neither training nor features,
# so a run resumes whatever they say ("eval": runs saved before config.evals).
EVAL_KEYS = ("evals", "eval_batch_size", "eval", "train_evals")


class ConfigMismatch(ValueError):
  """A run directory holds checkpoints made with a different config."""


def checkpoint_dir(workdir: str) -> str:
  return os.path.join(os.path.abspath(workdir), "checkpoints")


def make_manager(workdir: str, config: ml_collections.ConfigDict) -> ocp.CheckpointManager:
  keep = config.train.keep_checkpoints
  if keep <= 0:
    raise ValueError(f"config.train.keep_checkpoints must be positive, got {keep}")
  options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True)
  return ocp.CheckpointManager(checkpoint_dir(workdir), options=options, item_names=ITEMS)


def save(manager: ocp.CheckpointManager, step: int, state: Any, data_iter,
         config: ml_collections.ConfigDict) -> None:
  manager.save(step, args=ocp.args.Composite(
      state=ocp.args.StandardSave(state),
      data=grain.checkpoint.CheckpointSave(data_iter),
      config=ocp.args.JsonSave(metrics_writer.config_to_dict(config))))


def _diff_keys(a, b, prefix=""):
  if isinstance(a, dict) and isinstance(b, dict):
    out = []
    for k in sorted(set(a) | set(b)):
      out += _diff_keys(a.get(k), b.get(k), f"{prefix}{k}.")
    return out
  return [] if a == b else [f"{prefix[:-1]}: {a!r} -> {b!r}"]


def restore_latest(manager: ocp.CheckpointManager, abstract_state: Any, data_iter,
                   config: ml_collections.ConfigDict) -> tuple[Any, int]:
  """Restores the newest checkpoint into `data_iter` and a state shaped like
  `abstract_state`; returns (None, 0) when there is none."""
  step = manager.latest_step()
  if step is None:
    return None, 0
  saved = manager.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore()))["config"]
  current = metrics_writer.config_to_dict(config)
  differences = _diff_keys(*({k: v for k, v in c.items() if k not in EVAL_KEYS}
                             for c in (saved, current)))
  if differences:
    raise ConfigMismatch(
        f"{manager.directory} holds checkpoints of a different config; use a new --workdir "
        "or the same config. Differences (saved -> now): " + "; ".join(differences))
  restored = manager.restore(step, args=ocp.args.Composite(
      state=ocp.args.StandardRestore(abstract_state),
      data=grain.checkpoint.CheckpointRestore(data_iter)))
  return restored["state"], step


def restore_state(workdir: str, abstract_state: Any, step: int | None = None) -> tuple[Any, dict, int]:
  """Restores only (state, config dict, step) of a finished or running run."""
  directory = checkpoint_dir(workdir)
  if not os.path.isdir(directory):
    raise FileNotFoundError(f"{workdir}: no checkpoints directory ({directory})")
  manager = ocp.CheckpointManager(directory, item_names=ITEMS)
  step = manager.latest_step() if step is None else step
  if step is None:
    raise FileNotFoundError(f"{directory}: no checkpoint")
  restored = manager.restore(step, args=ocp.args.Composite(
      state=ocp.args.StandardRestore(abstract_state), config=ocp.args.JsonRestore()))
  return restored["state"], restored["config"], step
