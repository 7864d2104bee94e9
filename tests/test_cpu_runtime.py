"""The CPU defaults: XLA flags added on import, huge-page malloc for the CLI."""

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


def test_huge_page_env_is_added_once_and_keeps_other_tunables(monkeypatch):
  monkeypatch.setattr(cpu_runtime, "_thp_available", lambda: True)
  monkeypatch.setattr(cpu_runtime.platform, "libc_ver", lambda: ("glibc", "2.36"))
  if sys.platform != "linux":
    pytest.skip("glibc tunables are Linux-only")
  env = cpu_runtime.huge_page_env({"GLIBC_TUNABLES": "glibc.malloc.arena_max=2"})
  assert env["GLIBC_TUNABLES"] == "glibc.malloc.arena_max=2:" + cpu_runtime.TUNABLE
  assert cpu_runtime.huge_page_env(env) is None  # Re-executed already: never loops.
  assert cpu_runtime.huge_page_env({"GLIBC_TUNABLES": cpu_runtime.TUNABLE}) is None
  assert cpu_runtime.huge_page_env({"CTTP_XLA_DEFAULTS": "0"}) is None
  monkeypatch.setattr(cpu_runtime, "_thp_available", lambda: False)
  assert cpu_runtime.huge_page_env({}) is None


def test_console_entry_points_reexecute_before_importing_the_experiment(monkeypatch):
  from cttp_jax import cli  # pylint: disable=g-import-not-at-top
  events = []
  monkeypatch.setattr(cpu_runtime, "reexec_with_huge_pages", lambda: events.append("reexec"))

  class FakeModule:
    main = staticmethod(lambda argv: events.append(("main", argv)))

  monkeypatch.setattr(cli.importlib, "import_module",
                      lambda name: events.append(name) or FakeModule)
  monkeypatch.setattr(sys, "argv", ["cttp-sweep", "--preset", "tiny"])
  cli.sweep()
  assert events == ["reexec", "experiments.batch_size_sweep", ("main", ["--preset", "tiny"])]
