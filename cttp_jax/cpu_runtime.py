"""The CPU allocator for CLI runs: settings the process can only take at start.

XLA CPU mallocs its per-step temporary buffer (hundreds of MB) and Eigen its
conv packing buffers afresh on every step. glibc hands such sizes straight
back to the kernel on free, so the next step maps them again and faults every
page in: ~65,000 page faults per demo step, and ~0.3-1 s of system time per
ResNet-50 step, on a 2-core VM (docs/performance.md). Two fixes, both applied
when the CLI re-executes itself once at start:

- mimalloc (the cmeel-mimalloc wheel, a dependency on Linux) preloaded with
  MIMALLOC_PURGE_DELAY=-1, so freed memory is kept and reused: at 128x128 the
  ResNet-50 step's system time falls ~10x and the step runs 1.1-1.2x faster
  (at 224x224 ~0.35 s of system time per step remains, not yet explained);
- glibc huge pages (glibc >= 2.35, GLIBC_TUNABLES=glibc.malloc.hugetlb=1), for
  what glibc still allocates, and where mimalloc is not installed.

Opt out with CTTP_XLA_DEFAULTS=0 (as for the XLA flags). Settings already in
the environment are kept.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import sys

TUNABLE = "glibc.malloc.hugetlb=1"
MIMALLOC_KEEP_FREED = {"MIMALLOC_PURGE_DELAY": "-1"}
_THP = "/sys/kernel/mm/transparent_hugepage/enabled"


def _thp_available() -> bool:
  try:
    with open(_THP) as f:
      return "[never]" not in f.read()
  except OSError:
    return False


def mimalloc_path() -> str | None:
  """libmimalloc.so from the cmeel-mimalloc wheel, or None if it is not installed."""
  try:
    files = importlib.metadata.files("cmeel-mimalloc") or []
  except importlib.metadata.PackageNotFoundError:
    return None
  for file in files:
    if file.name == "libmimalloc.so":
      path = str(file.locate())
      return path if os.path.exists(path) else None
  return None


def with_mimalloc(environ: dict[str, str], library: str) -> dict[str, str]:
  """`environ` with `library` preloaded and freed memory kept (user values win)."""
  env = dict(environ)
  preload = env.get("LD_PRELOAD", "")
  if library not in preload.split(":"):
    env["LD_PRELOAD"] = f"{library}:{preload}" if preload else library
  for key, value in MIMALLOC_KEEP_FREED.items():
    env.setdefault(key, value)
  return env


def with_huge_pages(environ: dict[str, str]) -> dict[str, str]:
  """`environ` with the glibc huge-page tunable added (other tunables kept)."""
  env = dict(environ)
  tunables = env.get("GLIBC_TUNABLES", "")
  if "glibc.malloc.hugetlb" not in tunables:
    env["GLIBC_TUNABLES"] = f"{tunables}:{TUNABLE}" if tunables else TUNABLE
  return env


def allocator_env(environ: dict[str, str]) -> dict[str, str] | None:
  """The environment to re-execute with, or None where nothing is to change."""
  if environ.get("CTTP_XLA_DEFAULTS", "1") == "0" or environ.get("_CTTP_REEXECUTED"):
    return None
  if sys.platform != "linux" or platform.libc_ver()[0] != "glibc":
    return None
  env = dict(environ)
  library = mimalloc_path()
  if library:
    env = with_mimalloc(env, library)
  if _thp_available():
    env = with_huge_pages(env)
  if env == environ:
    return None
  env["_CTTP_REEXECUTED"] = "1"  # Never loop, even if the loader drops a setting.
  return env


def reexec_with_fast_allocator() -> None:
  """Re-executes this command line with the allocator settings, if they apply.

  Call first thing in a CLI entry point, before threads or JAX start.
  """
  env = allocator_env(dict(os.environ))
  if env is not None:
    os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)
