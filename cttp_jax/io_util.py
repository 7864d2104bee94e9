"""Writing results so that no reader ever sees half a file."""

from __future__ import annotations

import json
import os
import tempfile
from typing import Any


def write_text_atomic(path: str, text: str) -> None:
  """Writes via a temporary file in the same directory and a rename."""
  directory = os.path.dirname(os.path.abspath(path))
  os.makedirs(directory, exist_ok=True)
  fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp_")
  try:
    with os.fdopen(fd, "w") as f:
      f.write(text)
    os.replace(tmp, path)
  except BaseException:
    if os.path.exists(tmp):
      os.remove(tmp)
    raise


def write_json_atomic(path: str, payload: Any) -> None:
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
