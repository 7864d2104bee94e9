"""An exclusive lock on a run directory, so two runs never share one.

    with workdir_lock.hold(workdir):   # raises WorkdirLocked if another run holds it
      ...train...

The lock is an `fcntl.flock` on `<workdir>/.lock`, a file recording the
holder's host, PID, start time and command line. The kernel releases a flock
when its process dies, however it dies, so a run killed with SIGKILL never
blocks the next; the next one finds the dead holder's record still in the file
and says it takes over. Leaving through Python (even by an error) empties it. The file is never
deleted (deleting a lock file lets two processes lock two different files), except with
the directory itself, when hold() created it and nothing else was written to it: a run
stopped by a check of its inputs leaves no workdir behind.

Multi-host runs: only process 0 takes the lock (the others write nothing to
the workdir but checkpoints, which orbax coordinates). flock works across
hosts only where the shared filesystem supports it (NFSv4 does).
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import json
import os
import socket
import sys
from typing import Iterator
import warnings

LOCK_FILE = ".lock"


class WorkdirLocked(RuntimeError):
  """Another running process holds the run directory."""


class StaleLockWarning(UserWarning):
  """The lock was left by a process that is no longer running; it was taken over."""


def _describe(holder: dict) -> str:
  return (f"PID {holder.get('pid', '?')} on {holder.get('host', '?')}, started "
          f"{holder.get('started', '?')} ({holder.get('command', '?')})")


def _read_holder(f) -> dict:
  f.seek(0)
  text = f.read()
  try:
    return json.loads(text) if text.strip() else {}
  except json.JSONDecodeError:
    return {"command": f"unreadable lock record {text[:80]!r}"}


def _alive(pid) -> bool:
  try:
    os.kill(int(pid), 0)
  except (OSError, ValueError, TypeError):
    return False
  return True


def _stale_message(path: str, holder: dict) -> str:
  if holder.get("host") == socket.gethostname() and not _alive(holder.get("pid")):
    state = "which is no longer running"
  else:
    state = "which no longer holds it"
  return f"{path}: taking over the lock left by {_describe(holder)}, {state}"


@contextlib.contextmanager
def hold(workdir: str, enabled: bool = True) -> Iterator[None]:
  """Holds the exclusive lock of `workdir` (created if needed) inside the block.

  Raises WorkdirLocked at once, naming the holder, if another process holds it.
  `enabled=False` (processes other than 0) holds nothing.
  """
  if not enabled:
    yield
    return
  created = not os.path.exists(workdir)
  os.makedirs(workdir, exist_ok=True)
  path = os.path.join(os.path.abspath(workdir), LOCK_FILE)
  # "a+": creates the file without emptying a holder's record before the lock is ours.
  f = open(path, "a+", encoding="utf-8")  # pylint: disable=consider-using-with
  locked = False
  try:
    try:
      fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
      raise WorkdirLocked(
          f"{workdir} is in use by another run: {_describe(_read_holder(f))}. Wait for it to "
          f"finish or use another --workdir (lock file {path})") from None
    locked = True
    holder = _read_holder(f)
    if holder:
      warnings.warn(_stale_message(path, holder), StaleLockWarning, stacklevel=3)
    f.seek(0)
    f.truncate()
    f.write(json.dumps({"host": socket.gethostname(), "pid": os.getpid(),
                        "started": datetime.datetime.now().isoformat(timespec="seconds"),
                        "command": " ".join(sys.argv)[:500]}))
    f.flush()
    yield
  finally:
    if locked:  # An exit through Python (even an error) leaves no holder behind.
      f.truncate(0)
      if created and os.listdir(workdir) == [LOCK_FILE]:
        _remove_unused(workdir, path)
    f.close()  # Releases the flock.


def _remove_unused(workdir: str, path: str) -> None:
  """Removes a run directory that hold() created and nothing but the lock was written to
  (the run stopped at a check of its inputs), while the lock is still held: a second
  process that opened the file in the meantime was refused at once (LOCK_NB), so none
  waits on it."""
  try:
    os.remove(path)
    os.rmdir(workdir)
  except OSError:
    pass  # Something else appeared in it: it stays.
