"""What made a result: the code's identity and the machine's, for runs and reports.

    provenance.code_identity()  # {"version", "source_hash", "git_commit", "git_dirty"}
    provenance.machine()        # {"cpu", "vector_extensions", "cores", ...}
    provenance.header()         # both, with the command line and the time: a report's top

`source_hash` is a SHA-256 over the installed source of the three packages
that make a figure (cttp_jax, data_prep, experiments): every file's path and
bytes, in sorted order, bytecode caches left out. It is the identity a
program checks (a run trained by other code is stale, docs/results.md); the
git commit and dirty flag (when the packages sit in a git checkout) are for a
reader to find the code. Computed once per process: a long study whose source
is edited while it runs keeps the identity it started with.
"""

from __future__ import annotations

import datetime
import functools
import hashlib
import importlib.metadata
import os
import platform
import shlex
import subprocess
import sys
from typing import Any

PACKAGES = ("cttp_jax", "data_prep", "experiments")
_SKIPPED_DIRS = {"__pycache__"}
_SKIPPED_SUFFIXES = (".pyc", ".pyo")
# The CPU features that decide which kernels XLA and PyTorch run (docs/performance.md).
VECTOR_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512_vnni",
                "avx512_bf16", "amx_tile", "amx_bf16", "amx_int8", "avx_vnni")


def repo_root() -> str:
  """The folder holding the packages: three levels above this file
  (<root>/cttp_jax/rundir/provenance.py)."""
  return os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def package_dirs() -> dict[str, str]:
  """{package: its directory}, found without importing experiments or data_prep."""
  root = repo_root()
  dirs = {}
  for name in PACKAGES:
    path = os.path.join(root, name)
    if os.path.isdir(path):
      dirs[name] = path
  return dirs


def source_hash(dirs: dict[str, str] | None = None) -> str:
  """SHA-256 (hex, first 16 digits) over every source file of `dirs` (default: ours)."""
  digest = hashlib.sha256()
  for name, directory in sorted((dirs or package_dirs()).items()):
    for root, subdirs, files in os.walk(directory):
      subdirs[:] = sorted(d for d in subdirs if d not in _SKIPPED_DIRS and not d.startswith("."))
      for file in sorted(files):
        if file.endswith(_SKIPPED_SUFFIXES) or file.startswith("."):
          continue
        path = os.path.join(root, file)
        rel = os.path.join(name, os.path.relpath(path, directory)).replace(os.sep, "/")
        digest.update(rel.encode() + b"\0")
        with open(path, "rb") as f:
          digest.update(f.read())
        digest.update(b"\0")
  return digest.hexdigest()[:16]


def _git(root: str, *args: str) -> str | None:
  try:
    out = subprocess.run(["git", "-C", root, *args], capture_output=True, text=True, timeout=10,
                         check=True)
  except (OSError, subprocess.SubprocessError):
    return None
  return out.stdout.strip()


def git_state(root: str | None = None) -> tuple[str | None, bool | None]:
  """(commit, dirty) of the checkout holding the packages; (None, None) outside one.

  Dirty: a tracked file of the packages differs from the commit, or an untracked,
  not ignored one sits among them (what the source hash would see).
  """
  root = root or repo_root()
  if not os.path.exists(os.path.join(root, ".git")):
    return None, None
  commit = _git(root, "rev-parse", "HEAD")
  if commit is None:
    return None, None
  status = _git(root, "status", "--porcelain", "--", *PACKAGES)
  return commit, bool(status)


def package_version() -> str:
  try:
    return importlib.metadata.version("cttp_jax")
  except importlib.metadata.PackageNotFoundError:
    return "unknown"


@functools.lru_cache(maxsize=1)
def code_identity() -> dict[str, Any]:
  """This process's code: version, source hash, git commit and dirty flag (cached)."""
  commit, dirty = git_state()
  return {"version": package_version(), "source_hash": source_hash(), "git_commit": commit,
          "git_dirty": dirty}


def describe_code(code: dict[str, Any] | None) -> str:
  """One line for a report: 'cttp_jax 0.1.0, source 1a2b..., commit abc1234 (dirty)'."""
  if not code:
    return "unknown code (made before code identities were recorded)"
  text = f"cttp_jax {code.get('version')}, source {code.get('source_hash')}"
  if code.get("git_commit"):
    text += f", commit {code['git_commit'][:10]}" + (" (dirty tree)" if code.get("git_dirty") else "")
  return text


def same_code(a: dict[str, Any] | None, b: dict[str, Any] | None) -> bool:
  """Whether two identities are the same code: their source hashes agree."""
  return bool(a and b and a.get("source_hash") and a.get("source_hash") == b.get("source_hash"))


def _cpuinfo() -> dict[str, str]:
  try:
    with open("/proc/cpuinfo") as f:
      text = f.read()
  except OSError:
    return {}
  info = {}
  for line in text.splitlines():
    if not line.strip():
      break  # The first processor's block is enough.
    key, _, value = line.partition(":")
    info[key.strip()] = value.strip()
  return info


@functools.lru_cache(maxsize=1)
def machine() -> dict[str, Any]:
  """The CPU's model, its vector / matrix extensions, core count and platform."""
  info = _cpuinfo()
  flags = set(info.get("flags", "").split())
  return {"cpu": info.get("model name") or platform.processor() or platform.machine(),
          "vector_extensions": [f for f in VECTOR_FLAGS if f in flags],
          "cores": os.cpu_count(), "platform": platform.platform(),
          "python": platform.python_version()}


def describe_machine(m: dict[str, Any] | None = None) -> str:
  """'AMD EPYC (2 cores; avx2, fma)': the line every speed figure is printed beside."""
  m = m or machine()
  ext = ", ".join(m.get("vector_extensions") or []) or "no vector extensions read"
  return f"{m.get('cpu')} ({m.get('cores')} cores; {ext})"


def isa_class(m: dict[str, Any] | None = None) -> str:
  """The kernel family a CPU gets: 'amx', 'avx512', 'avx2' or 'other' (numerics can differ
  between families, docs/results.md)."""
  ext = set((m or machine()).get("vector_extensions") or [])
  for name, flag in (("amx", "amx_tile"), ("avx512", "avx512f"), ("avx2", "avx2")):
    if flag in ext:
      return name
  return "other"


def command_line() -> str:
  """The command as the user typed it (console script name, not the interpreter)."""
  argv = list(sys.argv)
  if argv:
    argv[0] = os.path.basename(argv[0])
  return shlex.join(argv)


def header(command: str | None = None, started: float | None = None) -> dict[str, Any]:
  """What every report and results JSON carries at its top."""
  now = datetime.datetime.now(datetime.timezone.utc)
  out = {"code": code_identity(), "machine": machine(),
         "command": command if command is not None else command_line(),
         "written_utc": now.strftime("%Y-%m-%dT%H:%M:%SZ")}
  if started is not None:
    out["started_utc"] = datetime.datetime.fromtimestamp(
        started, datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
  return out


def markdown_header(head: dict[str, Any], wall_s: float | None = None,
                    data: str | None = None) -> str:
  """The 'How this was made' paragraph of a generated report (never typed by hand)."""
  lines = [f"**How this was made** (written by the command itself). Command: `{head['command']}`.",
           f"Code: {describe_code(head.get('code'))}.",
           f"Machine: {describe_machine(head.get('machine'))}, no GPU used." if head.get("machine")
           else "Machine: not recorded.",
           f"Written {head.get('written_utc')}."]
  if wall_s is not None:
    lines.append(f"Wall time of this invocation: {format_duration(wall_s)} "
                 "(a resumed invocation's covers only what it redid).")
  if data:
    lines.append(f"Data: {data}.")
  return " ".join(lines)


def format_duration(seconds: float) -> str:
  seconds = int(round(seconds))
  if seconds < 60:
    return f"{seconds} s"
  minutes, secs = divmod(seconds, 60)
  if minutes < 60:
    return f"{minutes} min {secs:02d} s"
  hours, minutes = divmod(minutes, 60)
  return f"{hours} h {minutes:02d} min"
