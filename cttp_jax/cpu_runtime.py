"""Huge-page malloc for CPU runs: a setting glibc reads only at process start.

XLA CPU mmaps its per-step temporary buffer (hundreds of MB) and Eigen its
conv packing buffers afresh on every step, and the kernel then faults each
4 KiB page in on first touch: ~65,000 page faults per demo step on a 2-core VM.
glibc >= 2.35 can ask for transparent huge pages (2 MiB) on those mmaps,
which removes almost all of them (docs/performance.md). The tunable must be
in the environment when the process starts, so the CLI re-executes itself
once with it set. Opt out with CTTP_XLA_DEFAULTS=0 (as for the XLA flags).
"""

from __future__ import annotations

import os
import platform
import sys

TUNABLE = "glibc.malloc.hugetlb=1"
_THP = "/sys/kernel/mm/transparent_hugepage/enabled"


def _thp_available() -> bool:
  try:
    with open(_THP) as f:
      return "[never]" not in f.read()
  except OSError:
    return False


def huge_page_env(environ: dict[str, str]) -> dict[str, str] | None:
  """The environment to re-execute with, or None where nothing is to change."""
  if environ.get("CTTP_XLA_DEFAULTS", "1") == "0" or environ.get("_CTTP_REEXECUTED"):
    return None
  if sys.platform != "linux" or platform.libc_ver()[0] != "glibc" or not _thp_available():
    return None
  tunables = environ.get("GLIBC_TUNABLES", "")
  if "glibc.malloc.hugetlb" in tunables:
    return None
  env = dict(environ)
  env["GLIBC_TUNABLES"] = f"{tunables}:{TUNABLE}" if tunables else TUNABLE
  env["_CTTP_REEXECUTED"] = "1"  # Never loop, even if glibc drops the tunable.
  return env


def reexec_with_huge_pages() -> None:
  """Re-executes this command line with huge-page malloc, if that applies.

  Call first thing in a CLI entry point, before threads or JAX start.
  """
  env = huge_page_env(dict(os.environ))
  if env is not None:
    os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)
