"""The console runtime: XLA CPU flags and the allocator set by setup(), nothing by import."""

import importlib
import os
import subprocess
import sys

import pytest

from cttp_jax import runtime

# The environment of a child that starts with none of the runtime's settings.
_RUNTIME_KEYS = ("XLA_FLAGS", "CTTP_XLA_DEFAULTS", "LD_PRELOAD", "_CTTP_REEXECUTED",
                 "MIMALLOC_PURGE_DELAY", "GLIBC_TUNABLES")


def _clean_env(**extra):
  env = {k: v for k, v in os.environ.items() if k not in _RUNTIME_KEYS}
  return {**env, **extra}


def _child(code, env):
  return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                        check=True).stdout.strip()


def test_importing_the_package_changes_no_environment():
  code = ("import os; before = dict(os.environ); import cttp_jax; "
          "print(dict(os.environ) == before)")
  assert _child(code, _clean_env()) == "True"
  # The library and the commands' modules set none of the runtime's settings
  # (jax, TensorFlow and OpenCV set their own variables on import).
  code = ("import os; keys = " + repr(_RUNTIME_KEYS) + "; "
          "before = [os.environ.get(k) for k in keys]; import cttp_jax.training.cttp, "
          "cttp_jax.cli.train, cttp_jax.cli.evaluate, cttp_jax.cli.convert_weights; "
          "print([os.environ.get(k) for k in keys] == before)")
  assert _child(code, _clean_env()) == "True"
  # The check the project's Structure issue names, verbatim.
  code = ("import os; f=os.environ.get('XLA_FLAGS'); import cttp_jax; "
          "assert os.environ.get('XLA_FLAGS')==f; print('ok')")
  assert _child(code, _clean_env(XLA_FLAGS="--xla_dump_to=/tmp/x")) == "ok"
  assert _child(code, _clean_env()) == "ok"


def test_xla_defaults_are_added_unless_opted_out_or_set():
  assert runtime.with_xla_defaults({})["XLA_FLAGS"].split() == list(runtime.CPU_XLA_FLAGS)
  assert runtime.with_xla_defaults({"XLA_FLAGS": "--xla_dump_to=/tmp/x"})["XLA_FLAGS"] == (
      "--xla_dump_to=/tmp/x " + " ".join(runtime.CPU_XLA_FLAGS))
  assert "XLA_FLAGS" not in runtime.with_xla_defaults({"CTTP_XLA_DEFAULTS": "0"})
  mine = "--xla_cpu_experimental_ynn_fusion_type=+individual_convolution --xla_dump_to=/tmp/x"
  assert runtime.with_xla_defaults({"XLA_FLAGS": mine})["XLA_FLAGS"] == mine


def test_the_test_process_has_the_xla_defaults():
  # tests/conftest.py sets them, as setup() does for a command.
  for flag in runtime.CPU_XLA_FLAGS:
    assert flag.split("=", 1)[0] in os.environ.get("XLA_FLAGS", "")


def test_allocator_env_is_added_once_and_keeps_the_users_settings(monkeypatch):
  if sys.platform != "linux":
    pytest.skip("LD_PRELOAD and glibc tunables are Linux-only")
  monkeypatch.setattr(runtime, "_thp_available", lambda: True)
  monkeypatch.setattr(runtime.platform, "libc_ver", lambda: ("glibc", "2.36"))
  monkeypatch.setattr(runtime, "mimalloc_path", lambda: "/lib/libmimalloc.so")
  env = runtime.allocator_env({"GLIBC_TUNABLES": "glibc.malloc.arena_max=2",
                               "LD_PRELOAD": "/lib/libmine.so"})
  assert env["GLIBC_TUNABLES"] == "glibc.malloc.arena_max=2:" + runtime.TUNABLE
  assert env["LD_PRELOAD"] == "/lib/libmimalloc.so:/lib/libmine.so"
  assert env["MIMALLOC_PURGE_DELAY"] == "0"  # Bounded memory (runtime.MIMALLOC_SETTINGS).
  assert runtime.allocator_env(env) is None  # Re-executed already: never loops.
  assert runtime.allocator_env({"CTTP_XLA_DEFAULTS": "0"}) is None
  mine = runtime.allocator_env({"MIMALLOC_PURGE_DELAY": "10"})
  assert mine["MIMALLOC_PURGE_DELAY"] == "10"
  done = {"GLIBC_TUNABLES": runtime.TUNABLE, "LD_PRELOAD": "/lib/libmimalloc.so",
          "MIMALLOC_PURGE_DELAY": "0"}
  assert runtime.allocator_env(done) is None  # Nothing to change: no re-exec.
  monkeypatch.setattr(runtime, "_thp_available", lambda: False)
  monkeypatch.setattr(runtime, "mimalloc_path", lambda: None)
  assert runtime.allocator_env({}) is None


def test_setup_sets_the_flags_and_preloads_mimalloc_in_one_reexecution():
  library = runtime.mimalloc_path()
  if library is None:
    pytest.skip("cmeel-mimalloc is a dependency on Linux x86_64 only")
  assert os.path.basename(library) == "libmimalloc.so" and os.path.exists(library)
  # A real re-execution: the child reports how often it started, its flags, and
  # whether its process mapped mimalloc.
  code = ("import os, sys; print('start', file=sys.stderr); from cttp_jax import runtime; "
          "runtime.setup(); print(os.environ.get('XLA_FLAGS', 'none')); "
          "print(any('libmimalloc' in line for line in open('/proc/self/maps')))")

  def child(env):
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True)
    return proc.stdout.split(), proc.stderr.split().count("start")

  assert child(_clean_env()) == ([*runtime.CPU_XLA_FLAGS, "True"], 2)  # Re-executed once.
  assert child(_clean_env(CTTP_XLA_DEFAULTS="0")) == (["none", "False"], 1)


@pytest.mark.parametrize("module", ["cttp_jax.cli.train", "cttp_jax.cli.t3_train", "cttp_jax.cli.evaluate",
                                    "cttp_jax.cli.convert_weights",
                                    "experiments.sweep.run", "experiments.baselines.run"])
def test_every_entry_point_sets_up_the_runtime_before_main(module, monkeypatch):
  entry = importlib.import_module(module)
  events = []
  monkeypatch.setattr(runtime, "setup", lambda: events.append("setup"))
  monkeypatch.setattr(entry, "main", lambda argv: events.append(argv))
  monkeypatch.setattr(sys, "argv", ["prog", "--workdir", "w"])
  entry.run()
  assert events == ["setup", ["--workdir", "w"]]
