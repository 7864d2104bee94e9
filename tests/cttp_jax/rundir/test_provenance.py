"""Code identity, stale runs, the golden comparison and the files' modes (docs/results.md)."""

from __future__ import annotations

import hashlib
import json
import os
import stat
import subprocess

import pytest

from cttp_jax.configs import tiny
from cttp_jax.rundir import io_util
from cttp_jax.rundir import provenance
from cttp_jax.rundir import run_record
from tests import golden
from tests import paths


def _tree(tmp_path, files):
  for rel, text in files.items():
    path = tmp_path / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
  return {"pkg": str(tmp_path / "pkg")}


def test_source_hash_against_hashlib_written_out(tmp_path):
  dirs = _tree(tmp_path, {"pkg/a.py": "x = 1\n", "pkg/sub/b.py": "y = 2\n",
                          "pkg/__pycache__/a.cpython-311.pyc": "junk", "pkg/c.pyc": "junk"})
  want = hashlib.sha256()
  for rel, text in (("pkg/a.py", "x = 1\n"), ("pkg/sub/b.py", "y = 2\n")):
    want.update(rel.encode() + b"\0" + text.encode() + b"\0")
  assert provenance.source_hash(dirs) == want.hexdigest()[:16]
  (tmp_path / "pkg" / "__pycache__" / "a.cpython-311.pyc").write_text("other junk")
  assert provenance.source_hash(dirs) == want.hexdigest()[:16]  # Caches do not count.
  (tmp_path / "pkg" / "sub" / "b.py").write_text("y = 3\n")
  assert provenance.source_hash(dirs) != want.hexdigest()[:16]  # One byte of source does.


def test_the_source_hash_covers_the_three_packages_of_this_checkout():
  root = paths.REPO
  assert provenance.repo_root() == root
  assert provenance.package_dirs() == {name: os.path.join(root, name)
                                       for name in ("cttp_jax", "data_prep", "experiments")}


def test_code_identity_names_this_checkout():
  code = provenance.code_identity()
  assert set(code) == {"version", "source_hash", "git_commit", "git_dirty"}
  assert len(code["source_hash"]) == 16
  root = provenance.repo_root()
  if os.path.exists(os.path.join(root, ".git")):
    head = subprocess.run(["git", "-C", root, "rev-parse", "HEAD"], capture_output=True,
                          text=True, check=True).stdout.strip()
    assert code["git_commit"] == head and isinstance(code["git_dirty"], bool)


def test_machine_and_isa_class():
  m = provenance.machine()
  assert m["cores"] == os.cpu_count() and m["cpu"]
  assert provenance.isa_class({"vector_extensions": ["avx2", "avx512f", "amx_tile"]}) == "amx"
  assert provenance.isa_class({"vector_extensions": ["avx2", "avx512f"]}) == "avx512"
  assert provenance.isa_class({"vector_extensions": ["avx2"]}) == "avx2"
  assert provenance.isa_class({"vector_extensions": []}) == "other"
  assert "cores" in provenance.describe_machine(m)


def _fake_run(workdir, code=None, config=None):
  os.makedirs(os.path.join(workdir, "checkpoints", "4"), exist_ok=True)
  if config is not None:
    with open(os.path.join(workdir, "config.json"), "w") as f:
      json.dump(json.loads(config.to_json_best_effort()), f)
  if code is not None:
    with open(os.path.join(workdir, run_record.RECORD_FILE), "w") as f:
      json.dump({"code": code, "resumed_by": []}, f)


def test_a_run_of_other_code_is_set_aside_and_retrained(tmp_path, capsys):
  config = tiny.get_config()
  current = str(tmp_path / "current")
  _fake_run(current, provenance.code_identity(), config)
  assert not run_record.prepare(current, config).stale and os.path.exists(current)

  old = str(tmp_path / "old")
  _fake_run(old, dict(provenance.code_identity(), source_hash="0" * 16), config)
  found = run_record.staleness(old, config)
  assert found.stale and "source 0000000000000000" in found.code and not found.config
  run_record.prepare(old, config, prog="cttp-test")
  assert not os.path.exists(old) and os.path.isdir(old + ".stale")
  assert "cttp-test: retraining" in capsys.readouterr().err

  unknown = str(tmp_path / "unknown")  # A run from before identities were recorded.
  _fake_run(unknown, None, config)
  assert "unknown identity" in run_record.staleness(unknown).code
  kept = run_record.prepare(unknown, config, reuse_stale=True)
  assert kept.stale and os.path.exists(unknown)  # --reuse-stale keeps it, and says so.
  assert "reusing the stale run" in capsys.readouterr().err


def test_a_run_of_another_config_is_retrained_even_with_reuse_stale(tmp_path):
  config = tiny.get_config()
  workdir = str(tmp_path / "run")
  _fake_run(workdir, provenance.code_identity(), config)
  other = tiny.get_config()
  other.loss.temperature = 0.1
  found = run_record.staleness(workdir, other)
  assert found.config == ["loss.temperature: 0.5 -> 0.1"]
  run_record.prepare(workdir, other, reuse_stale=True)
  assert not os.path.exists(workdir) and os.path.exists(workdir + ".stale")
  other.evals.linear_probe.epochs = 3  # Evaluation-only keys never make a run stale.
  _fake_run(workdir, provenance.code_identity(), other)
  other.evals.linear_probe.epochs = 7
  assert not run_record.staleness(workdir, other).stale


def test_the_record_lists_resumes_by_other_code(tmp_path):
  workdir = str(tmp_path)
  run_record.write(workdir)
  first = run_record.read(workdir)
  assert first["code"] == provenance.code_identity() and first["resumed_by"] == []
  run_record.write(workdir)  # The same code again: nothing added.
  assert run_record.read(workdir) == first
  other = dict(first, code=dict(first["code"], source_hash="f" * 16))
  with open(os.path.join(workdir, run_record.RECORD_FILE), "w") as f:
    json.dump(other, f)
  run_record.write(workdir)
  assert run_record.read(workdir)["resumed_by"] == [provenance.code_identity()]


def test_golden_differences_exact_and_coarse():
  want = {"per_run": {"a": 10.0, "b": [1, 2]}, "losses": {"r": [3.5, 3.4]}}
  assert golden.differences(want, want, exact=True) == []
  moved = {"per_run": {"a": 10.000001, "b": [1, 2]}, "losses": {"r": [3.5, 3.4]}}
  assert golden.differences(want, moved, exact=True) == ["per_run/a: 10.0 -> 10.000001"]
  assert golden.differences(want, moved, exact=False) == []  # Within the coarse tolerance.
  far = {"per_run": {"a": 30.0, "b": [1, 2]}, "losses": {"r": [3.5, 4.0]}, "new": 1}
  assert golden.differences(want, far, exact=False) == [
      "new: new (not in the golden)", "losses/r/1: 3.4 -> 4.0", "per_run/a: 10.0 -> 30.0"]


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_atomic_writes_follow_the_umask(tmp_path, umask):
  old = os.umask(umask)
  try:
    path = str(tmp_path / "out.json")
    io_util.write_json_atomic(path, {"a": 1})
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o666 & ~umask
    plain = str(tmp_path / "plain.txt")  # What open() gives, for comparison.
    with open(plain, "w") as f:
      f.write("x")
    assert stat.S_IMODE(os.stat(plain).st_mode) == stat.S_IMODE(os.stat(path).st_mode)
  finally:
    os.umask(old)


def test_json_with_provenance_puts_it_first(tmp_path):
  path = str(tmp_path / "r.json")
  io_util.write_json_atomic(path, {"z": {"b": 1, "a": 2}, "provenance": {"y": 1, "x": 2}, "a": 0})
  text = open(path).read()
  assert list(json.loads(text)) == ["provenance", "a", "z"]
  assert text.index('"x"') < text.index('"y"') and text.index('"a": 2') < text.index('"b": 1')


def test_a_run_begun_by_other_code_stays_stale_when_this_code_resumes_it(tmp_path):
  workdir = str(tmp_path)
  _fake_run(workdir, dict(provenance.code_identity(), source_hash="e" * 16))
  run_record.write(workdir)  # This code trained its last steps.
  assert run_record.read(workdir)["resumed_by"] == [provenance.code_identity()]
  assert "source eeeeeeeeeeeeeeee" in run_record.staleness(workdir).code  # Mixed code.
