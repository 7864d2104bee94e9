"""The warnings of the data side: Python warnings of one category, so that a console
command prints each as one line (`cttp-data: warning: ...`, cttp_jax/cli/common.py) and a
library caller can filter or record them (instead of the root logger's `WARNING:root:`)."""

from __future__ import annotations

import os
import sys
import warnings

# Warnings of these packages are the project's own: printed as their message alone.
_OWN_PACKAGES = ("cttp_jax", "data_prep", "experiments")


class DataWarning(UserWarning):
  """Something in the input data that a build works around or that looks wrong."""


def warn(message: str) -> None:
  """Warns with `message` (a DataWarning), attributed to the caller's caller."""
  warnings.warn(message, DataWarning, stacklevel=3)


def show_as(prog: str) -> None:
  """Prints every Python warning of this process as `prog: warning: message` on stderr,
  one line per warning, instead of Python's `file.py:line: Category: message` and the
  source line; another package's warning keeps its category and place in brackets.
  For console entry points only (a process setting): importing the library changes no
  warning state."""
  def show(message, category, filename, lineno, file=None, line=None):
    del line
    text = str(message)
    if category.__module__.split(".")[0] not in _OWN_PACKAGES:
      text += f" [{category.__name__}, {os.path.basename(filename)}:{lineno}]"
    try:
      (file or sys.stderr).write(f"{prog}: warning: {text}\n")
    except OSError:
      pass  # Nowhere to write (stderr closed), as with Python's own hook.
  warnings.showwarning = show
