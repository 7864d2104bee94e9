"""Orbax checkpoints of a run: train state, grain iterator state and config.

Orbax writes each checkpoint to a temporary directory and renames it when
complete, so a run killed mid-save leaves only whole checkpoints behind. A
checkpoint damaged afterwards (a file deleted or cut short) is found on
resume: it fails the cheap check of `damage` or its restore, is reported by
step and file, moved aside to `checkpoints/<step>.corrupt` (never deleted),
and the newest good checkpoint is used instead (docs/training.md, Reliability).
"""

from __future__ import annotations

import contextlib
import contextvars
import copy
import os
from typing import Any, Callable
import warnings

import grain
import ml_collections
import orbax.checkpoint as ocp

from cttp_jax.configs import common as config_defaults
from cttp_jax.rundir import config_io

ITEMS = ("state", "data", "config")
# Config sections of evaluation only: they change neither training nor features,
# so a run resumes whatever they say ("eval": runs saved before config.evals).
EVAL_KEYS = ("evals", "eval_batch_size", "eval", "train_evals")
# Fields added to the configs after runs were saved without them, with the value
# that keeps the step those runs took; a saved config lacking one had that value.
ADDED_FIELDS = {"loss.num_negatives": 0, "loss.init_bias": -10.0, "train.chunk_size": 0,
                "data.cache_dtype": "float32", "train.chunk_loop": "auto", "loss.pairs": "",
                "loss.hard_negative_beta": 0.0, "loss.debias_tau_plus": 0.0,
                "loss.ifm_epsilon": 0.0, "loss.ifm_alpha": 1.0, "loss.pose_kernel_deg": 0.0,
                "loss.pose_kernel_mm": 0.0, "loss.pose_kernel_mix": 0.25,
                "data.sampler": config_defaults.SAMPLER_DEFAULTS,
                "data.view_augment": config_defaults.VIEW_AUGMENT_DEFAULTS,
                "loss.negative_block": 0, "data.sampler.batch_block": 0}
# What every saved checkpoint holds (orbax 0.12): its commit marker and step
# metadata, each item's commit marker, and the state's tree metadata and index.
COMMIT_FILE = "commit_success.txt"
REQUIRED_FILES = ("_CHECKPOINT_METADATA", COMMIT_FILE,
                  *(os.path.join(item, COMMIT_FILE) for item in ITEMS),
                  os.path.join("state", "_METADATA"), os.path.join("state", "manifest.ocdbt"))


class ConfigMismatch(ValueError):
  """A run directory holds checkpoints made with a different config."""


class NoUsableCheckpoint(RuntimeError):
  """Every checkpoint of a run is damaged or cannot be restored."""


class DamagedCheckpointWarning(UserWarning):
  """A checkpoint was skipped (and moved aside) for an older, intact one."""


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
      config=ocp.args.JsonSave(config_io.config_to_dict(config))))


def damage(step_dir: str) -> str | None:
  """What is wrong with the saved checkpoint `step_dir` ("<file>: <problem>"), or None.

  Cheap: the files every checkpoint has are present, and every file opens and
  is not empty. A file cut short passes; its restore then fails.
  """
  for name in REQUIRED_FILES:
    if not os.path.isfile(os.path.join(step_dir, name)):
      return f"{os.path.join(step_dir, name)}: missing"
  for root, _, files in os.walk(os.path.join(step_dir, "state")):
    for name in files:
      path = os.path.join(root, name)
      try:
        with open(path, "rb") as f:
          if not f.read(1) and os.sep + "d" + os.sep in path:
            return f"{path}: empty"
      except OSError as e:
        return f"{path}: unreadable ({e.strerror})"
  return None


def _restore_problem(error: BaseException, step_dir: str) -> str:
  """One line saying which file of `step_dir` a restore failed on, and why: the
  innermost error of the chain that names a path in it (tensorstore's names the
  array and the file), else the outermost."""
  chain = []
  while error is not None and error not in chain:
    chain.append(error)
    error = error.__cause__ or error.__context__
  lines = [next((l.strip() for l in str(e).splitlines() if l.strip()), type(e).__name__)
           for e in chain]
  naming = [line for line in lines if step_dir in line]
  if naming:
    return f"restore failed: {naming[-1][:400]}"
  return f"{step_dir}: restore failed: {lines[0][:400]}"


def move_aside(step_dir: str) -> str:
  """Renames a damaged checkpoint `<step>` to `<step>.corrupt` (or .corrupt.N); returns it."""
  target, n = f"{step_dir}.corrupt", 1
  while os.path.exists(target):
    target, n = f"{step_dir}.corrupt.{n}", n + 1
  os.replace(step_dir, target)
  return target


def diff_keys(a, b, prefix=""):
  """Lines "key: a -> b" for every leaf where the nested dicts a and b differ."""
  if isinstance(a, dict) and isinstance(b, dict):
    out = []
    for k in sorted(set(a) | set(b)):
      out += diff_keys(a.get(k), b.get(k), f"{prefix}{k}.")
    return out
  return [] if a == b else [f"{prefix[:-1]}: {a!r} -> {b!r}"]


def _with_added_fields(saved: dict, current: dict) -> dict:
  """`saved` with the ADDED_FIELDS it lacks and `current` has (a T3 config has
  none of them), at their values. A field's key is its dotted path, at any depth."""
  saved = copy.deepcopy(saved)
  for key, value in ADDED_FIELDS.items():
    *sections, field = key.split(".")
    into, have = saved, current
    for section in sections:
      into, have = into.get(section), (have or {}).get(section)
      if not isinstance(into, dict):
        break
    else:
      if field not in into and isinstance(have, dict) and field in have:
        into[field] = copy.deepcopy(value)
  return saved


# What a run may change when it is extended (cttp-train --extend): its length and
# the log / checkpoint rhythm derived from it.
LENGTH_KEYS = ("train.num_examples", "train.num_epochs", "train.log_every_steps",
               "train.checkpoint_every_steps")
_EXTENDING = contextvars.ContextVar("extending", default=False)


@contextlib.contextmanager
def extending():
  """Within it, a checkpoint whose config differs only in LENGTH_KEYS is resumed (the
  run continues for the new length); cttp-train --extend."""
  token = _EXTENDING.set(True)
  try:
    yield
  finally:
    _EXTENDING.reset(token)


def check_same_config(directory: str, saved: dict, config: ml_collections.ConfigDict) -> None:
  """Raises ConfigMismatch, listing the differing keys, unless `saved` is `config`
  up to its evaluation-only sections (EVAL_KEYS), and, while `extending()`, its length."""
  current = config_io.config_to_dict(config)
  saved = _with_added_fields(saved, current)
  differences = diff_keys(*({k: v for k, v in c.items() if k not in EVAL_KEYS}
                             for c in (saved, current)))
  if _EXTENDING.get():
    differences = [d for d in differences if d.split(":")[0] not in LENGTH_KEYS]
  if differences:
    raise ConfigMismatch(
        f"{directory} holds checkpoints of a different config; use a new --workdir "
        "or the same config. Differences (saved -> now): " + "; ".join(differences))


def restore_newest_good(manager: ocp.CheckpointManager, restore: Callable[[int], Any], *,
                        move_damaged: bool = True) -> tuple[Any, int | None]:
  """(restore(step), step) for the newest checkpoint that passes `damage` and restores.

  A checkpoint failing `damage` is moved aside at once (with `move_damaged`); one
  whose restore fails is moved aside only once an older one restored, since a
  failure of every restore is more likely a changed program than damage.
  ConfigMismatch is never taken for damage. Returns (None, None) without
  checkpoints; raises NoUsableCheckpoint, listing each step tried, when none works.
  """
  directory = str(manager.directory)
  tried, failed_restores = [], []
  for step in sorted(manager.all_steps(), reverse=True):
    step_dir = os.path.join(directory, str(step))
    problem = damage(step_dir)
    if problem is None:
      try:
        restored = restore(step)
      except ConfigMismatch:
        raise
      except Exception as e:  # pylint: disable=broad-except  (orbax/tensorstore raise many kinds)
        problem = _restore_problem(e, step_dir)
        failed_restores.append(step_dir)
      else:
        _report_skipped(tried, step, failed_restores if move_damaged else [])
        return restored, step
    elif move_damaged:
      problem += f"; moved to {move_aside(step_dir)}"
    tried.append(f"step {step}: {problem}")
  if tried:
    raise NoUsableCheckpoint(f"{directory}: no checkpoint can be restored. Tried: " +
                             " | ".join(tried) + ". Move the checkpoints directory away to "
                             "train from scratch.")
  return None, None


def _report_skipped(tried: list[str], step: int, failed_restores: list[str]) -> None:
  """Moves the newer checkpoints whose restore failed aside and warns about all skipped."""
  if not tried:
    return
  moved = [f"{d} -> {move_aside(d)}" for d in failed_restores]
  warnings.warn(f"skipped damaged checkpoint(s): {' | '.join(tried)}. Using step {step} instead"
                + (f"; moved aside: {', '.join(moved)}" if moved else ""),
                DamagedCheckpointWarning, stacklevel=3)


def restore_latest(manager: ocp.CheckpointManager, abstract_state: Any, data_iter,
                   config: ml_collections.ConfigDict, move_damaged: bool = True
                   ) -> tuple[Any, int]:
  """Restores the newest good checkpoint into `data_iter` and a state shaped like
  `abstract_state`; returns (None, 0) when there is none. A checkpoint of a
  different config is refused (ConfigMismatch). Only one process of a
  multi-host run should move damaged checkpoints aside (`move_damaged`)."""
  def restore(step):
    saved = manager.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore()))
    check_same_config(str(manager.directory), saved["config"], config)
    return manager.restore(step, args=ocp.args.Composite(
        state=ocp.args.StandardRestore(abstract_state),
        data=grain.checkpoint.CheckpointRestore(data_iter)))["state"]

  state, step = restore_newest_good(manager, restore, move_damaged=move_damaged)
  if step is not None:
    manager.reload()  # Steps moved aside are gone from its list.
  return state, step or 0


def restore_state(workdir: str, abstract_state: Any, step: int | None = None) -> tuple[Any, dict, int]:
  """Restores only (state, config dict, step) of a finished or running run: `step`,
  or the newest good checkpoint (a damaged newer one is skipped with a warning,
  and left where it is)."""
  directory = checkpoint_dir(workdir)
  if not os.path.isdir(directory):
    raise FileNotFoundError(f"{workdir}: no checkpoints directory ({directory})")
  manager = ocp.CheckpointManager(directory, item_names=ITEMS)

  def restore(s):
    restored = manager.restore(s, args=ocp.args.Composite(
        state=ocp.args.StandardRestore(abstract_state), config=ocp.args.JsonRestore()))
    return restored["state"], restored["config"]

  if step is not None:
    if step not in manager.all_steps():
      raise FileNotFoundError(f"{directory}: no checkpoint of step {step}; it has "
                              f"{', '.join(map(str, manager.all_steps())) or 'none'}")
    return (*restore(step), step)
  restored, step = restore_newest_good(manager, restore, move_damaged=False)
  if step is None:
    raise FileNotFoundError(f"{directory}: no checkpoint")
  return (*restored, step)
