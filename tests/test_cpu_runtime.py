"""The CPU defaults: XLA flags added on import, mimalloc and huge pages for the CLI."""

import os
import subprocess
import sys

import pytest

from cttp_jax import cpu_runtime


def _flags_after_import(env):
  code = "import os, cttp_jax; print(os.environ.get('XLA_FLAGS', ''))"
  return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                        check=True).stdout.strip()


def test_import_adds_cpu_xla_flags_unless_opted_out_or_set():
  env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "CTTP_XLA_DEFAULTS")}
  import cttp_jax  # pylint: disable=g-import-not-at-top
  assert _flags_after_import(env).split() == list(cttp_jax.CPU_XLA_FLAGS)
  assert _flags_after_import({**env, "CTTP_XLA_DEFAULTS": "0"}) == ""
  mine = "--xla_cpu_experimental_ynn_fusion_type=+individual_convolution --xla_dump_to=/tmp/x"
  assert _flags_after_import({**env, "XLA_FLAGS": mine}) == mine


def test_allocator_env_is_added_once_and_keeps_the_users_settings(monkeypatch):
  if sys.platform != "linux":
    pytest.skip("LD_PRELOAD and glibc tunables are Linux-only")
  monkeypatch.setattr(cpu_runtime, "_thp_available", lambda: True)
  monkeypatch.setattr(cpu_runtime.platform, "libc_ver", lambda: ("glibc", "2.36"))
  monkeypatch.setattr(cpu_runtime, "mimalloc_path", lambda: "/lib/libmimalloc.so")
  env = cpu_runtime.allocator_env({"GLIBC_TUNABLES": "glibc.malloc.arena_max=2",
                                   "LD_PRELOAD": "/lib/libmine.so"})
  assert env["GLIBC_TUNABLES"] == "glibc.malloc.arena_max=2:" + cpu_runtime.TUNABLE
  assert env["LD_PRELOAD"] == "/lib/libmimalloc.so:/lib/libmine.so"
  assert env["MIMALLOC_PURGE_DELAY"] == "-1"
  assert cpu_runtime.allocator_env(env) is None  # Re-executed already: never loops.
  assert cpu_runtime.allocator_env({"CTTP_XLA_DEFAULTS": "0"}) is None
  mine = cpu_runtime.allocator_env({"MIMALLOC_PURGE_DELAY": "10"})
  assert mine["MIMALLOC_PURGE_DELAY"] == "10"
  done = {"GLIBC_TUNABLES": cpu_runtime.TUNABLE, "LD_PRELOAD": "/lib/libmimalloc.so",
          "MIMALLOC_PURGE_DELAY": "-1"}
  assert cpu_runtime.allocator_env(done) is None  # Nothing to change: no re-exec.
  monkeypatch.setattr(cpu_runtime, "_thp_available", lambda: False)
  monkeypatch.setattr(cpu_runtime, "mimalloc_path", lambda: None)
  assert cpu_runtime.allocator_env({}) is None


def test_mimalloc_is_found_and_preloaded_by_the_reexecution():
  library = cpu_runtime.mimalloc_path()
  if library is None:
    pytest.skip("cmeel-mimalloc is a dependency on Linux x86_64 only")
  assert os.path.basename(library) == "libmimalloc.so" and os.path.exists(library)
  # A real re-execution: the child reports which allocator its process mapped.
  code = ("from cttp_jax import cpu_runtime; "
          "cpu_runtime.reexec_with_fast_allocator(); "
          "print(any('libmimalloc' in line for line in open('/proc/self/maps')))")
  env = {k: v for k, v in os.environ.items()
         if k not in ("LD_PRELOAD", "_CTTP_REEXECUTED", "CTTP_XLA_DEFAULTS")}
  out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       check=True).stdout.split()
  assert out == ["True"]


def test_console_entry_points_reexecute_before_importing_the_experiment(monkeypatch):
  from cttp_jax import cli  # pylint: disable=g-import-not-at-top
  events = []
  monkeypatch.setattr(cpu_runtime, "reexec_with_fast_allocator", lambda: events.append("reexec"))

  class FakeModule:
    main = staticmethod(lambda argv: events.append(("main", argv)))

  monkeypatch.setattr(cli.importlib, "import_module",
                      lambda name: events.append(name) or FakeModule)
  monkeypatch.setattr(sys, "argv", ["cttp-sweep", "--preset", "tiny"])
  cli.sweep()
  assert events == ["reexec", "experiments.batch_size_sweep", ("main", ["--preset", "tiny"])]
