"""Process settings for the console commands, applied once at start by `setup()`.

Two kinds of setting only take effect before the work starts, so the library
never applies them on import; every entry point's `run()` calls `setup()`
first, and tests/conftest.py calls `set_xla_defaults()` for the test process.

XLA CPU flags (read when the JAX backend starts): convolutions through XLA's
Eigen runtime instead of YNNPACK, whose weight-gradient convs are slow; the
train step runs 1.15-1.5x faster (docs/reports/cpu_benchmarks/report.md). A flag the user set
is never overridden.

The allocator (read when the process starts, hence a one-time re-execution).
XLA CPU mallocs its per-step temporary buffer (hundreds of MB) and Eigen its
conv packing buffers afresh on every step. glibc hands such sizes straight
back to the kernel on free, so the next step maps them again and faults every
page in: ~65,000 page faults per demo step, and ~0.3-1 s of system time per
ResNet-50 step, on a 2-core VM (docs/reports/cpu_benchmarks/report.md). Two fixes:

- mimalloc (the cmeel-mimalloc wheel, a dependency on Linux) preloaded. With
  MIMALLOC_PURGE_DELAY=-1 it keeps all freed memory: at 128x128 the ResNet-50
  step's system time falls ~10x and the step runs 1.1-1.2x faster, but a
  process that trains and evaluates several runs keeps every freed peak (the
  demo sweep's two runs at batch 128 and 256: 10.1 GB). The default is
  MIMALLOC_PURGE_DELAY=0 (freed memory handed back at once): the same two runs
  peak at 2.5 GB and take 1.18x as long (293 s against 248 s, AMD EPYC, 2 cores,
  benchmarks/allocator.py, docs/performance.md). Set MIMALLOC_PURGE_DELAY=-1
  yourself for speed where memory allows: a value you set is kept;
- glibc huge pages (glibc >= 2.35, GLIBC_TUNABLES=glibc.malloc.hugetlb=1), for
  what glibc still allocates, and where mimalloc is not installed.

Opt out of all of it with CTTP_XLA_DEFAULTS=0. Settings already in the
environment are kept.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import sys
from typing import Mapping

# Convolutions through XLA's Eigen runtime instead of YNNPACK (see above).
CPU_XLA_FLAGS = ("--xla_cpu_experimental_ynn_fusion_type=-individual_convolution",)
TUNABLE = "glibc.malloc.hugetlb=1"
# Freed memory back to the kernel at once: bounded memory for multi-run commands (above).
MIMALLOC_SETTINGS = {"MIMALLOC_PURGE_DELAY": "0"}
_THP = "/sys/kernel/mm/transparent_hugepage/enabled"


def _opted_out(environ: Mapping[str, str]) -> bool:
  return environ.get("CTTP_XLA_DEFAULTS", "1") == "0"


def with_xla_defaults(environ: Mapping[str, str]) -> dict[str, str]:
  """`environ` with CPU_XLA_FLAGS added to XLA_FLAGS (a flag already set wins)."""
  env = dict(environ)
  if _opted_out(env):
    return env
  flags = env.get("XLA_FLAGS", "")
  for flag in CPU_XLA_FLAGS:
    if flag.split("=", 1)[0] not in flags:
      flags = f"{flags} {flag}".strip()
  env["XLA_FLAGS"] = flags
  return env


def set_xla_defaults() -> None:
  """Adds the XLA CPU defaults to this process's environment; call before JAX starts."""
  os.environ.update(with_xla_defaults(os.environ))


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


def with_mimalloc(environ: Mapping[str, str], library: str) -> dict[str, str]:
  """`environ` with `library` preloaded and MIMALLOC_SETTINGS (user values win)."""
  env = dict(environ)
  preload = env.get("LD_PRELOAD", "")
  if library not in preload.split(":"):
    env["LD_PRELOAD"] = f"{library}:{preload}" if preload else library
  for key, value in MIMALLOC_SETTINGS.items():
    env.setdefault(key, value)
  return env


def with_huge_pages(environ: Mapping[str, str]) -> dict[str, str]:
  """`environ` with the glibc huge-page tunable added (other tunables kept)."""
  env = dict(environ)
  tunables = env.get("GLIBC_TUNABLES", "")
  if "glibc.malloc.hugetlb" not in tunables:
    env["GLIBC_TUNABLES"] = f"{tunables}:{TUNABLE}" if tunables else TUNABLE
  return env


def allocator_env(environ: Mapping[str, str]) -> dict[str, str] | None:
  """The environment to re-execute with, or None where nothing is to change."""
  if _opted_out(environ) or environ.get("_CTTP_REEXECUTED"):
    return None
  if sys.platform != "linux" or platform.libc_ver()[0] != "glibc":
    return None
  env = dict(environ)
  library = mimalloc_path()
  if library:
    env = with_mimalloc(env, library)
  if _thp_available():
    env = with_huge_pages(env)
  if env == dict(environ):
    return None
  env["_CTTP_REEXECUTED"] = "1"  # Never loop, even if the loader drops a setting.
  return env


def reexec_with_fast_allocator() -> None:
  """Re-executes this command line with the allocator settings, if they apply."""
  env = allocator_env(os.environ)
  if env is not None:
    os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)


def setup() -> None:
  """The runtime of a console command: XLA CPU defaults, then the allocator.

  Call first thing in an entry point, before JAX's backend starts; the
  re-executed process inherits the flags and finds nothing more to change.
  """
  set_xla_defaults()
  reexec_with_fast_allocator()
