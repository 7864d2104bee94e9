"""What the console commands share: one-line errors, for the command line and for bad input.

Every command's parser has --debug: with it, an error in the input shows its
traceback instead of the one line `prog: error: message`.
"""

from __future__ import annotations

import argparse
import contextlib
import sys

from cttp_jax.rundir import workdir_lock
from data_prep import data_warnings

# Input a user can fix. loader.ConfigError, dataset.DatasetError,
# checkpointing.ConfigMismatch and the trainers' config checks are ValueErrors;
# a missing run or checkpoint is a FileNotFoundError; an unwritable or
# misplaced path one of the other OSErrors; a run directory in use is locked;
# a run whose every checkpoint is damaged has none usable (checked by name, so
# that parsing arguments does not import orbax).
USER_ERRORS = (ValueError, FileNotFoundError, PermissionError, FileExistsError,
               NotADirectoryError, IsADirectoryError, workdir_lock.WorkdirLocked)
_USER_ERROR_NAMES = ("NoUsableCheckpoint",)


class ArgumentParser(argparse.ArgumentParser):
  """argparse whose errors are one line, `prog: error: message`, exit status 2."""

  def __init__(self, prog: str, description: str, **kwargs):
    super().__init__(prog=prog, description=description,
                     formatter_class=argparse.RawDescriptionHelpFormatter, **kwargs)
    self.add_argument("--debug", action="store_true",
                      help="show the traceback of an error in the input")

  def error(self, message: str):
    fail(self.prog, message)


def fail(prog: str, message) -> None:
  """Ends the command with `prog: error: message` on stderr and exit status 2."""
  sys.stderr.write(f"{prog}: error: {message}\n")
  raise SystemExit(2)


def warn(prog: str, message) -> None:
  """Prints `prog: warning: message` on stderr."""
  sys.stderr.write(f"{prog}: warning: {message}\n")


def show_warnings_as(prog: str) -> None:
  """Every warning of this process printed as `prog: warning: message`, one line
  (data_prep/data_warnings.py). For console entry points only."""
  data_warnings.show_as(prog)


def plural(count: int, word: str) -> str:
  """'1 step', '3 steps'."""
  return f"{count} {word}{'' if count == 1 else 's'}"


def is_user_error(error: BaseException) -> bool:
  return isinstance(error, USER_ERRORS) or type(error).__name__ in _USER_ERROR_NAMES


def _message(error: BaseException) -> str:
  if isinstance(error, OSError) and error.filename and error.strerror:
    return f"{error.filename}: {error.strerror}"
  return str(error)


@contextlib.contextmanager
def on_interrupt(prog: str):
  """Training stopped by SIGINT / SIGTERM (loop.TrainingInterrupted, after a
  checkpoint): one line, `prog: stopped by SIGINT at step N ...; rerun ... to resume`,
  and the exit status a shell gives that signal (130, 143)."""
  try:
    yield
  except RuntimeError as e:
    if type(e).__name__ != "TrainingInterrupted":
      raise
    sys.stderr.write(f"{prog}: {e}\n")
    raise SystemExit(e.exit_code) from None


@contextlib.contextmanager
def exit_on_user_error(prog: str, debug: bool = False):
  """Turns a user error raised inside into `fail(prog, ...)`, no traceback (unless `debug`),
  and an interrupted training into its one line (on_interrupt)."""
  try:
    with on_interrupt(prog):
      yield
  except Exception as e:  # pylint: disable=broad-except
    if debug or not is_user_error(e):
      raise
    fail(prog, _message(e))
