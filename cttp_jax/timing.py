"""Where a long job's time goes: named phase durations, collected across the library.

    with timing.record() as timer:              # the job (cttp-sweep) opens a record
      with timing.phase("dataset"):             # any code, library included, names
        ...                                     # what it is doing
    print(timing.table(timer.seconds))

Phases nest and are exclusive: a phase's seconds exclude those of the phases
opened inside it, so a record's phases add up to its wall time (the rest is
"other"). Outside a record `phase` costs nothing but two clock reads.
"""

from __future__ import annotations

import contextlib
import functools
import time
from typing import Iterator, Mapping

OTHER = "other"


class PhaseTimer:
  """Exclusive seconds per phase name, and how many times each was entered."""

  def __init__(self):
    self.seconds: dict[str, float] = {}
    self.counts: dict[str, int] = {}
    self.start = time.perf_counter()
    self._open: list[list] = []  # [name, start of its current stretch]

  def enter(self, name: str) -> None:
    now = time.perf_counter()
    if self._open:  # Pause the enclosing phase.
      self._add(self._open[-1][0], now - self._open[-1][1])
    self._open.append([name, now])
    self.counts[name] = self.counts.get(name, 0) + 1

  def exit(self) -> None:
    now = time.perf_counter()
    name, since = self._open.pop()
    self._add(name, now - since)
    if self._open:  # Resume the enclosing phase.
      self._open[-1][1] = now

  def _add(self, name: str, seconds: float) -> None:
    self.seconds[name] = self.seconds.get(name, 0.0) + seconds

  def breakdown(self) -> dict[str, float]:
    """{phase: seconds}, largest first, with OTHER the wall time no phase covered."""
    wall = time.perf_counter() - self.start
    out = dict(sorted(self.seconds.items(), key=lambda kv: -kv[1]))
    out[OTHER] = max(0.0, wall - sum(self.seconds.values()))
    return out


_RECORDS: list[PhaseTimer] = []


@contextlib.contextmanager
def record() -> Iterator[PhaseTimer]:
  """Collects the phases run inside it (from any module) into a new PhaseTimer."""
  timer = PhaseTimer()
  _RECORDS.append(timer)
  try:
    yield timer
  finally:
    _RECORDS.remove(timer)


@contextlib.contextmanager
def phase(name: str) -> Iterator[None]:
  """Counts the time inside it as `name` in every open record."""
  timers = list(_RECORDS)
  for timer in timers:
    timer.enter(name)
  try:
    yield
  finally:
    for timer in timers:
      timer.exit()


def table(seconds: Mapping[str, float], counts: Mapping[str, int] | None = None) -> str:
  """A plain-text table of a breakdown: phase, seconds, share of the total, times entered."""
  total = sum(seconds.values()) or 1.0
  width = max([len("phase")] + [len(k) for k in seconds])
  lines = [f"{'phase':<{width}}  {'seconds':>8}  {'share':>6}  {'times':>5}"]
  for name, s in seconds.items():
    times = (counts or {}).get(name, "")
    lines.append(f"{name:<{width}}  {s:8.1f}  {100 * s / total:5.1f}%  {times:>5}")
  lines.append(f"{'total':<{width}}  {total:8.1f}")
  return "\n".join(lines)


def timed(name: str):
  """Decorator: every call of the function is a `phase(name)`."""
  def wrap(fn):
    @functools.wraps(fn)
    def timed_fn(*args, **kwargs):
      with phase(name):
        return fn(*args, **kwargs)
    return timed_fn
  return wrap
