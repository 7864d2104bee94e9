"""A run's training metrics: `metrics.jsonl` (one JSON line per logged step) and TensorBoard.

The run's config.json is cttp_jax/rundir/config_io.py's.
"""

from __future__ import annotations

import json
import os
from typing import Any, Mapping

METRICS_FILE = "metrics.jsonl"


def read_metrics(workdir: str) -> list[dict[str, Any]]:
  """The run's logged records, in order ([] before its first log)."""
  path = os.path.join(workdir, METRICS_FILE)
  if not os.path.exists(path):
    return []
  with open(path) as f:
    return [json.loads(line) for line in f if line.strip()]


class MetricsWriter:
  """Appends one JSON line per logged step, mirrored to TensorBoard.

  On resume, lines beyond the restored step (logged after the last checkpoint
  by the killed run) are dropped: those steps are about to be redone.
  """

  def __init__(self, workdir: str, enabled: bool = True, resume_step: int = 0):
    self.enabled = enabled
    self.last: dict[str, Any] = {}
    self._tb = None
    if not enabled:
      return
    self._path = os.path.join(workdir, METRICS_FILE)
    kept = [m for m in read_metrics(workdir) if m.get("step", 0) <= resume_step]
    tmp = self._path + ".tmp"
    with open(tmp, "w") as f:
      f.writelines(json.dumps(m) + "\n" for m in kept)
    os.replace(tmp, self._path)
    self._file = open(self._path, "a")
    from tensorboardX import SummaryWriter  # pylint: disable=g-import-not-at-top
    self._tb = SummaryWriter(os.path.join(workdir, "tensorboard"), purge_step=resume_step + 1)

  def write(self, step: int, scalars: Mapping[str, float]) -> None:
    self.last = dict(scalars)
    if not self.enabled:
      return
    self._file.write(json.dumps({"step": int(step), **{k: float(v) for k, v in scalars.items()
                                                       if k != "step"}}) + "\n")
    self._file.flush()
    for key, value in scalars.items():
      if key != "step":
        self._tb.add_scalar(f"train/{key}", float(value), int(step))

  def close(self) -> None:
    if self.enabled:
      self._file.close()
      self._tb.close()
