"""Golden figures: what the tiny sweep and each tiny study compute, committed in
tests/golden/<name>.json and compared on every test run (docs/results.md).

Training and evaluation are deterministic on one kind of CPU, so on the kind a
golden was made on (its `provenance.isa_class`: amx, avx512, avx2) every figure
must match exactly. Another kind runs other XLA kernels, whose float sums
differ in their last bits and then grow over training; there the check is
coarse (COARSE_*) and says so, until that kind's entry is added.

A change that moves a figure updates the golden in the same commit:

    # The sweep:
    CTTP_UPDATE_GOLDEN=1 python -m pytest -q tests/experiments/sweep/test_sweep.py -k golden
    # The studies:
    CTTP_UPDATE_GOLDEN=1 python -m pytest -q -m slow -k "tiny and (ablation or study or baselines)"

and its commit message names the committed reports it invalidates (docs/results.md).
"""

from __future__ import annotations

import json
import math
import os
from typing import Any, Mapping

from cttp_jax.rundir import metrics_writer
from cttp_jax.rundir import provenance

GOLDEN_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "golden")
UPDATE_ENV = "CTTP_UPDATE_GOLDEN"
# Timing and machine-dependent fields: never part of a golden.
_TIMING_KEYS = ("train_s", "eval_s", "wall_s", "compile_s", "pairs_per_s", "time_breakdown_s",
                "time_breakdown_counts")
# Across kinds of CPU: a figure in percent may move this many points, a loss this share.
COARSE_PERCENT_POINTS = 15.0
COARSE_RELATIVE = 0.05


# What names the code, the machine or a path rather than a figure.
_IDENTITY_KEYS = ("code", "inputs", "encoder", "provenance", "dataset", "runs", "workdir")


def _kept(key: str, value: Any) -> bool:
  if key in _TIMING_KEYS or key in _IDENTITY_KEYS or key.endswith("_s"):
    return False
  return not (isinstance(value, str) and os.path.isabs(value))  # A path of this machine.


def _strip(x: Any) -> Any:
  if isinstance(x, dict):
    return {k: _strip(v) for k, v in x.items() if _kept(k, v)}
  if isinstance(x, (list, tuple)):
    return [_strip(v) for v in x]
  return x


def loss_curves(run_dirs) -> dict[str, list[float]]:
  """{run name: its logged training losses}: the most sensitive figure of all."""
  return {os.path.basename(d): [m["loss"] for m in metrics_writer.read_metrics(d)]
          for d in run_dirs}


def figures(per_run: Any, run_dirs=()) -> dict[str, Any]:
  """A study's figures as compared: its per-run results (timings left out) and the
  training losses of its runs."""
  return {"per_run": _strip(json.loads(json.dumps(per_run))), "losses": loss_curves(run_dirs)}


def _path(name: str) -> str:
  return os.path.join(GOLDEN_DIR, f"{name}.json")


def _flatten(x: Any, prefix: str = "") -> dict[str, Any]:
  if isinstance(x, dict):
    out = {}
    for k, v in x.items():
      out.update(_flatten(v, f"{prefix}{k}/"))
    return out
  if isinstance(x, list):
    out = {}
    for i, v in enumerate(x):
      out.update(_flatten(v, f"{prefix}{i}/"))
    return out
  return {prefix[:-1]: x}


def differences(want: Any, got: Any, exact: bool) -> list[str]:
  """'key: golden -> now' for every figure that differs (exactly, or beyond the coarse
  tolerance), and every key present on one side only."""
  w, g = _flatten(want), _flatten(got)
  out = [f"{k}: missing now" for k in sorted(set(w) - set(g))]
  out += [f"{k}: new (not in the golden)" for k in sorted(set(g) - set(w))]
  for k in sorted(set(w) & set(g)):
    a, b = w[k], g[k]
    if exact or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (a, b)):
      same = a == b or (isinstance(a, float) and isinstance(b, float)
                        and math.isnan(a) and math.isnan(b))
    elif k.startswith("losses/") or "loss" in k:
      same = abs(a - b) <= COARSE_RELATIVE * max(abs(a), 1e-9)
    else:
      same = abs(a - b) <= COARSE_PERCENT_POINTS
    if not same:
      out.append(f"{k}: {a!r} -> {b!r}")
  return out


def check(name: str, got: Mapping[str, Any]) -> str:
  """Compares `got` with golden `name` for this kind of CPU; returns what was checked
  ('exact', 'coarse' or 'updated'). With CTTP_UPDATE_GOLDEN=1 writes it instead.
  Raises AssertionError listing the differences."""
  path, isa = _path(name), provenance.isa_class()
  stored = {}
  if os.path.exists(path):
    with open(path) as f:
      stored = json.load(f)
  entries = stored.get("by_isa", {})
  if os.environ.get(UPDATE_ENV) == "1":
    entries[isa] = {"machine": provenance.machine(), "code": provenance.code_identity(),
                    "figures": got}
    os.makedirs(GOLDEN_DIR, exist_ok=True)
    with open(path, "w") as f:
      json.dump({"about": "tests/golden.py: figures a fresh tiny run must reproduce",
                 "by_isa": entries}, f, indent=1, sort_keys=True)
      f.write("\n")
    return "updated"
  if not entries:
    raise AssertionError(f"no golden {path}: make it with {UPDATE_ENV}=1 (tests/golden.py)")
  exact = isa in entries
  want = entries[isa]["figures"] if exact else next(iter(entries.values()))["figures"]
  diff = differences(want, json.loads(json.dumps(got)), exact)
  if diff:
    # Figures that moved or went missing first; keys only added (a new evaluator) last.
    added = [d for d in diff if d.endswith(": new (not in the golden)")]
    diff = [d for d in diff if d not in added] + added
    shown = "\n  ".join(diff[:25]) + (f"\n  ... {len(diff) - 25} more" if len(diff) > 25 else "")
    raise AssertionError(
        f"golden {name} ({'exact, ' + isa if exact else 'coarse: no ' + isa + ' entry'}): "
        f"{len(diff) - len(added)} figure(s) moved or missing, {len(added)} new:\n  {shown}\n"
        "If the change is meant, rerun with "
        f"{UPDATE_ENV}=1, commit tests/golden/{name}.json with it, and name the committed "
        "reports it invalidates in the commit message (docs/results.md).")
  return "exact" if exact else "coarse"


def fingerprint() -> str:
  """12 hex digits over every golden's figures (all CPU kinds): what docs/results.md
  records beside each report, so that a moved golden shows which reports may be stale."""
  import hashlib  # pylint: disable=g-import-not-at-top
  digest = hashlib.sha256()
  for name in sorted(os.listdir(GOLDEN_DIR)):
    if name.endswith(".json"):
      with open(os.path.join(GOLDEN_DIR, name)) as f:
        entries = json.load(f).get("by_isa", {})
      figures = {isa: e["figures"] for isa, e in sorted(entries.items())}
      digest.update(name.encode() + json.dumps(figures, sort_keys=True).encode())
  return digest.hexdigest()[:12]
