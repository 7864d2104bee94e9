"""What the console commands share: one-line errors, for the command line and for bad input."""

from __future__ import annotations

import argparse
import contextlib
import sys

# Input a user can fix. loader.ConfigError, dataset.DatasetError,
# checkpointing.ConfigMismatch and train's config checks are ValueErrors; a
# missing run or checkpoint is a FileNotFoundError.
USER_ERRORS = (ValueError, FileNotFoundError)


class ArgumentParser(argparse.ArgumentParser):
  """argparse whose errors are one line, `prog: error: message`, exit status 2."""

  def __init__(self, prog: str, description: str, **kwargs):
    super().__init__(prog=prog, description=description,
                     formatter_class=argparse.RawDescriptionHelpFormatter, **kwargs)

  def error(self, message: str):
    fail(self.prog, message)


def fail(prog: str, message) -> None:
  """Ends the command with `prog: error: message` on stderr and exit status 2."""
  sys.stderr.write(f"{prog}: error: {message}\n")
  raise SystemExit(2)


@contextlib.contextmanager
def exit_on_user_error(prog: str):
  """Turns a USER_ERRORS exception raised inside into `fail(prog, ...)`: no traceback."""
  try:
    yield
  except USER_ERRORS as e:
    fail(prog, e)
