"""Writing results so that no reader ever sees half a file."""

from __future__ import annotations

import json
import os
import tempfile
from typing import Any, Callable


def write_atomic(path: str, write: Callable[[str], None], prefix: str = ".tmp_") -> None:
  """`write(tmp)` into a temporary file beside `path`, then a rename: no reader ever
  sees half a file, and the file gets the mode the umask gives (follow_umask)."""
  directory = os.path.dirname(os.path.abspath(path))
  os.makedirs(directory, exist_ok=True)
  fd, tmp = tempfile.mkstemp(dir=directory, prefix=prefix, suffix=os.path.splitext(path)[1])
  os.close(fd)
  try:
    write(tmp)
    follow_umask(tmp)
    os.replace(tmp, path)
  finally:
    if os.path.exists(tmp):
      os.remove(tmp)


def write_text_atomic(path: str, text: str) -> None:
  """Writes via a temporary file in the same directory and a rename."""
  def write(tmp):
    with open(tmp, "w") as f:
      f.write(text)
  write_atomic(path, write)


def follow_umask(path: str) -> None:
  """Gives a file made by tempfile.mkstemp (always 0600) the mode an ordinary
  open() would have: 0666 less the process's umask (0644 under the common 022)."""
  umask = os.umask(0)
  os.umask(umask)
  os.chmod(path, 0o666 & ~umask)


def write_json_atomic(path: str, payload: Any) -> None:
  """Keys sorted at every level, but a top-level "provenance" (what made the file:
  cttp_jax/rundir/provenance.py) comes first, where a reader looks."""
  if isinstance(payload, dict) and "provenance" in payload:
    ordered = json.loads(json.dumps(payload, sort_keys=True))  # Sorted at every level.
    payload = {"provenance": ordered.pop("provenance"), **ordered}
    write_text_atomic(path, json.dumps(payload, indent=2))
    return
  write_text_atomic(path, json.dumps(payload, indent=2, sort_keys=True))


def save_figure(fig, path: str, dpi: int = 120, tight: bool = True) -> str:
  """Saves a matplotlib figure (atomically: a temporary file, then a rename) and closes it."""
  import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
  directory = os.path.dirname(os.path.abspath(path))
  os.makedirs(directory, exist_ok=True)
  root, ext = os.path.splitext(path)
  tmp = f"{root}.tmp{ext}"
  try:
    fig.savefig(tmp, dpi=dpi, bbox_inches="tight" if tight else None)
    os.replace(tmp, path)
  finally:
    plt.close(fig)
    if os.path.exists(tmp):
      os.remove(tmp)
  return path
