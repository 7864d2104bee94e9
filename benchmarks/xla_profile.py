"""Where a jitted XLA CPU computation spends its time, by kind of operation.

Traces a few calls with jax.profiler (a Perfetto JSON trace, so no xprof or
TensorBoard is needed to read it), matches each traced thunk to its HLO
instruction in the compiled module, and sums the time per category:

  conv fwd / conv dgrad / conv wgrad   forward, input- and weight-gradient convs
  transpose                            layout copies (mostly feeding wgrad convs)
  reduce                               fusions with a reduction (BatchNorm stats, sums)
  elementwise                          other loop fusions (BN apply, ReLU, masks, Adam)
  dot / other

Needs XLA_FLAGS=--xla_cpu_enable_xprof_traceme=true set before jax starts.
"""

from __future__ import annotations

import collections
import glob
import gzip
import json
import os
import re
import tempfile
from typing import Any, Callable

_INSTR = re.compile(r"\s*(?:ROOT )?%(\S+) = (\S+) ([\w-]+)\(")
_COMPUTATION = re.compile(r"^(?:ENTRY )?%(\S+) .*\{\s*$")


def _computations(hlo: str) -> dict[str, list[str]]:
  comps, name = {}, None
  for line in hlo.splitlines():
    m = _COMPUTATION.match(line)
    if m:
      name = m.group(1)
      comps[name] = []
    elif name is not None:
      comps[name].append(line)
  return comps


def _category(lines: list[str], shape: str, opcode: str) -> str:
  body = "\n".join(lines)
  bwd = "transpose(jvp(" in body
  if opcode == "convolution" or " convolution(" in body:
    if not bwd:
      return "conv fwd"
    # A weight gradient's output is the kernel: one of its dims per spatial tap.
    dims = [int(d) for d in re.findall(r"\d+", shape.split("{")[0])]
    return "conv wgrad" if len(dims) == 4 and sorted(dims)[1] <= 7 else "conv dgrad"
  if " dot(" in body or opcode == "dot":
    return "dot"
  if opcode in ("transpose", "copy") or (" transpose(" in body and " reduce(" not in body):
    return "transpose"
  if " reduce(" in body or opcode == "reduce":
    return "reduce"
  if opcode == "fusion":
    return "elementwise"
  return "other"


def classify(hlo: str) -> dict[str, str]:
  """Top-level instruction name -> category, for the ENTRY computation."""
  comps = _computations(hlo)
  entry = next((n for n in comps if hlo.find("ENTRY %" + n) >= 0), None)
  out = {}
  for line in comps.get(entry, []):
    m = _INSTR.match(line)
    if not m:
      continue
    name, shape, opcode = m.groups()
    called = re.search(r"calls=%([\w.-]+)", line)
    body = comps.get(called.group(1), []) if called else []
    out[name] = _category(body + [line], shape, opcode)
  return out


def profile(fn: Callable[[], Any], compiled_text: str, calls: int = 3) -> dict:
  """Runs fn() `calls` times under the profiler; returns ms per call by category."""
  import jax  # pylint: disable=g-import-not-at-top
  kinds = classify(compiled_text)
  with tempfile.TemporaryDirectory() as d:
    with jax.profiler.trace(d, create_perfetto_trace=True):
      for _ in range(calls):
        jax.block_until_ready(fn())
    trace = sorted(glob.glob(os.path.join(d, "**", "*.trace.json.gz"), recursive=True))[-1]
    events = json.load(gzip.open(trace))
  events = events["traceEvents"] if isinstance(events, dict) else events
  per_cat, per_op = collections.Counter(), collections.Counter()
  for e in events:
    if e.get("ph") == "X" and e.get("name") in kinds:
      per_cat[kinds[e["name"]]] += e.get("dur", 0) / 1e3 / calls
      per_op[e["name"]] += e.get("dur", 0) / 1e3 / calls
  top = [{"op": n, "category": kinds[n], "ms": round(v, 2)} for n, v in per_op.most_common(12)]
  return {"ms_by_category": {k: round(v, 1) for k, v in per_cat.most_common()},
          "traced_ms": round(sum(per_cat.values()), 1), "top_ops": top}
