"""A run's record of the code that trained it, and what to do with a stale run.

Every run directory gets `provenance.json` when its training starts: the code
identity (cttp_jax/rundir/provenance.py) and the machine, and, on each later resume by
other code that trains steps, one entry under "resumed_by". A run is **stale**
when it holds checkpoints and either some of its steps were trained by other code
than this process's (or it has no record: it was made before identities were
recorded) or its config differs
(up to the evaluation-only sections, checkpointing.EVAL_KEYS).

The commands that train (`cttp-train`, the sweep, the studies) call
`prepare(workdir, config, reuse_stale)` first: a stale run is set aside to
`<workdir>.stale` (the previous one there is replaced) and trained afresh, with
a line that says so; with `reuse_stale` a run stale by its code only is
resumed (or kept, when finished) and reported as stale. A run whose config
differs is never resumed (checkpointing.ConfigMismatch).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
from typing import Any

import ml_collections

from cttp_jax.rundir import io_util
from cttp_jax.rundir import provenance

RECORD_FILE = "provenance.json"
STALE_SUFFIX = ".stale"


def read(workdir: str) -> dict[str, Any] | None:
  path = os.path.join(workdir, RECORD_FILE)
  if not os.path.exists(path):
    return None
  with open(path) as f:
    return json.load(f)


def write(workdir: str) -> None:
  """Records this process's code in `workdir` (first start) or appends it (a resume by
  other code). Called by the training loop once the run's checkpoints are checked."""
  code, record = provenance.code_identity(), read(workdir)
  if record is None:
    record = {"code": code, "machine": provenance.machine(),
              "created_utc": provenance.header()["written_utc"], "resumed_by": []}
  elif provenance.same_code(record.get("code"), code) or any(
      provenance.same_code(r, code) for r in record.get("resumed_by", [])):
    return
  else:
    record.setdefault("resumed_by", []).append(code)
  io_util.write_json_atomic(os.path.join(workdir, RECORD_FILE), record)


def record_extension(workdir: str, from_step: int, to_step: int) -> None:
  """Notes in provenance.json that the run was continued (cttp-train --extend)."""
  record = read(workdir) or {}
  record.setdefault("extended", []).append(
      {"from_step": from_step, "to_step": to_step, "code": provenance.code_identity(),
       "utc": provenance.header()["written_utc"]})
  io_util.write_json_atomic(os.path.join(workdir, RECORD_FILE), record)


def has_checkpoints(workdir: str) -> bool:
  ckpt = os.path.join(workdir, "checkpoints")
  return os.path.isdir(ckpt) and any(name.isdigit() for name in os.listdir(ckpt))


def config_differences(workdir: str, config: ml_collections.ConfigDict) -> list[str]:
  """The training-relevant keys where the run's saved config.json and `config` differ."""
  from cttp_jax.rundir import checkpointing  # pylint: disable=g-import-not-at-top  (orbax)
  from cttp_jax.rundir import config_io  # pylint: disable=g-import-not-at-top
  path = os.path.join(workdir, config_io.CONFIG_FILE)
  if not os.path.exists(path):
    return []
  with open(path) as f:
    saved = json.load(f)
  try:
    checkpointing.check_same_config(workdir, saved, config)
  except checkpointing.ConfigMismatch as e:
    return str(e).split("Differences (saved -> now): ", 1)[-1].split("; ")
  return []


@dataclasses.dataclass(frozen=True)
class Staleness:
  code: str | None = None    # Why the code differs, or None.
  config: list[str] = dataclasses.field(default_factory=list)  # Differing keys.

  @property
  def stale(self) -> bool:
    return bool(self.code or self.config)

  def describe(self) -> str:
    parts = ([self.code] if self.code else []) + (
        [f"config differs ({'; '.join(self.config)})"] if self.config else [])
    return "; ".join(parts)


def staleness(workdir: str, config: ml_collections.ConfigDict | None = None) -> Staleness:
  """How the run in `workdir` differs from this process's code and `config`."""
  if not has_checkpoints(workdir):
    return Staleness()
  record = read(workdir)
  code = provenance.code_identity()
  reason = None
  if record is None:
    reason = "trained by code of unknown identity (no provenance.json)"
  else:
    # Current only if every step was trained by this code: a run resumed by it after
    # other code began it is still of mixed code.
    trained = [record.get("code")] + list(record.get("resumed_by", []))
    other = [c for c in trained if not provenance.same_code(c, code)]
    if other:
      reason = (f"trained by {provenance.describe_code(other[0])}; this is "
                f"{provenance.describe_code(code)}")
  return Staleness(reason, config_differences(workdir, config) if config is not None else [])


def set_aside(workdir: str) -> str:
  """Moves a stale run to `<workdir>.stale` (replacing an older one); returns the new path."""
  target = workdir.rstrip(os.sep) + STALE_SUFFIX
  if os.path.exists(target):
    shutil.rmtree(target)
  os.replace(workdir, target)
  return target


def prepare(workdir: str, config: ml_collections.ConfigDict, reuse_stale: bool = False,
            prog: str = "cttp") -> Staleness:
  """Before training in `workdir`: sets a stale run aside (says so on stderr) so that
  it is trained afresh, or with `reuse_stale` keeps one stale by its code only.
  Returns the run's staleness as found (a reused stale run's, for the report)."""
  if not has_checkpoints(workdir):
    return Staleness()
  from cttp_jax.rundir import workdir_lock  # pylint: disable=g-import-not-at-top
  with workdir_lock.hold(workdir):  # Never set aside a run another process is training.
    return _prepare_unlocked(workdir, config, reuse_stale, prog)


def _length_keys(differences: list[str]) -> list[str] | None:
  """The differing keys when all are a run's length (checkpointing.LENGTH_KEYS), else None."""
  from cttp_jax.rundir import checkpointing  # pylint: disable=g-import-not-at-top  (orbax)
  keys = [d.split(":", 1)[0] for d in differences]
  return keys if keys and all(k in checkpointing.LENGTH_KEYS for k in keys) else None


def _saved_overrides(workdir: str, keys: list[str]) -> str:
  """`--config.k=v ...` giving `keys` the values of the run's saved config.json."""
  from cttp_jax.rundir import config_io  # pylint: disable=g-import-not-at-top
  saved = config_io.read_config(workdir)
  out = []
  for key in keys:
    value = saved
    for part in key.split("."):
      value = value[part]
    out.append(f"--config.{key}={value}")
  return " ".join(out)


def _is_longer(workdir: str, config: ml_collections.ConfigDict) -> bool:
  """Whether `config` trains longer than the run's saved config, in the unit both use."""
  from cttp_jax.rundir import config_io  # pylint: disable=g-import-not-at-top
  saved, now = config_io.read_config(workdir).train, config.train
  for key in ("num_examples", "num_epochs"):
    if saved.get(key) and now.get(key):
      return now[key] > saved[key]
  return True  # Epochs against examples: --extend tells (a shorter length trains nothing).


def _prepare_unlocked(workdir, config, reuse_stale, prog) -> Staleness:
  found = staleness(workdir, config)
  if not found.stale:
    return found
  length = _length_keys(found.config)
  if length and (read(workdir) or {}).get("extended"):
    # A run continued with --extend is this command's run, longer: never set aside for that.
    extend = ("to continue it to this length, add --extend; "
              if _is_longer(workdir, config) else "")
    raise ValueError(
        f"{workdir} was extended with --extend ({RECORD_FILE}), so its length is not this "
        f"command's ({'; '.join(found.config)}); to use it, rerun with its length: "
        f"{_saved_overrides(workdir, length)}; {extend}to train this length afresh, use "
        "another --workdir. The run is left as it is")
  if reuse_stale and not found.config:
    sys.stderr.write(f"{prog}: warning: reusing the stale run {workdir} (--reuse-stale): "
                     f"{found.describe()}\n")
    return found
  moved = set_aside(workdir)
  hint = ("pass --extend to continue a run for a new length (constant learning rate only), "
          "--reuse-stale" if length else "pass --reuse-stale")
  sys.stderr.write(f"{prog}: retraining {workdir}: {found.describe()}. The old run is kept in "
                   f"{moved}; {hint} to keep using runs of other code.\n")
  return Staleness()
