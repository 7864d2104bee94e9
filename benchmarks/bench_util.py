"""Timing, machine description and tables shared by the benchmark scripts."""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import time
from typing import Any, Callable


def time_steps(step: Callable[[], Any], steps: int, warmup: int) -> dict:
  """Times `step` (which must block until its work is done) one call at a time.

  The first call (compilation, allocation) is reported apart as compile_s.
  The median step is robust to a neighbour's burst of load; the process CPU
  time per step shows the work done whatever the load (both threads counted);
  page faults and system time per step show what memory mapping costs.
  """
  t0 = time.perf_counter()
  result = step()
  compile_s = time.perf_counter() - t0
  for _ in range(warmup):
    step()
  walls, cpus = [], []
  usage = resource.getrusage(resource.RUSAGE_SELF)
  for _ in range(steps):
    w, c = time.perf_counter(), time.process_time()
    result = step()
    walls.append(time.perf_counter() - w)
    cpus.append(time.process_time() - c)
  after = resource.getrusage(resource.RUSAGE_SELF)
  return {"compile_s": compile_s, "step_ms": 1e3 * statistics.median(walls),
          "step_ms_min": 1e3 * min(walls), "cpu_ms": 1e3 * statistics.median(cpus),
          "sys_ms": 1e3 * (after.ru_stime - usage.ru_stime) / steps,
          "page_faults": (after.ru_minflt - usage.ru_minflt) / steps,
          "result": result}


def model_parser(doc: str, steps: int, repeats: int) -> argparse.ArgumentParser:
  """The options the step benchmarks share: which model, how many steps, rounds."""
  parser = argparse.ArgumentParser(description=doc,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--model", default="demo", help="demo, reference or resnet50")
  parser.add_argument("--image", type=int, help="input size (default: the model's)")
  parser.add_argument("--batch", type=int, help="pairs per step (default: the model's)")
  parser.add_argument("--steps", type=int, default=steps)
  parser.add_argument("--repeats", type=int, default=repeats)
  parser.add_argument("--worker", help=argparse.SUPPRESS)
  return parser


def peak_rss_mb() -> float:
  return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def machine_info() -> dict:
  """CPU model, its vector / matrix extensions (cttp_jax/rundir/provenance.py), core count and
  library versions, printed beside every figure (numbers differ between CPU kinds)."""
  from cttp_jax.rundir import provenance  # pylint: disable=g-import-not-at-top
  versions = {}
  for mod in ("jax", "jaxlib", "flax", "torch", "numpy"):
    try:
      versions[mod] = __import__(mod).__version__
    except ImportError:
      pass
  m = provenance.machine()
  return {"cpu": m["cpu"], "vector_extensions": m["vector_extensions"],
          "isa_class": provenance.isa_class(m), "cores": m["cores"], "versions": versions,
          "described": provenance.describe_machine(m)}


def summarise(results: dict[str, list[dict]], reference: str | None,
              rate_key: str = "pairs_per_s") -> list[dict]:
  """Medians over the runs of each variant, with the ratio to `reference`."""
  ref = statistics.median(o[rate_key] for o in results[reference]) if reference else None
  rows = []
  for name, runs in results.items():
    if not runs:
      continue
    med = lambda k: statistics.median(o[k] for o in runs if k in o)
    row = {"variant": name, "runs": len(runs)}
    for k in (rate_key, "step_ms", "cpu_ms", "sys_ms", "page_faults", "compile_s", "peak_rss_mb",
              "gflops_per_s"):
      if any(k in o for o in runs):
        row[k] = med(k)
    row["ratio"] = row[rate_key] / ref if ref else None
    rows.append(row)
  return rows


def format_table(rows: list[dict]) -> str:
  if not rows:
    return "(no results)"
  keys = [k for k in rows[0] if k != "runs"]
  lines = ["  ".join(f"{k:>12}" for k in keys)]
  for row in rows:
    cells = []
    for k in keys:
      v = row.get(k)
      cells.append(f"{v:>12}" if isinstance(v, str) else
                   f"{'-':>12}" if v is None else f"{v:>12.2f}" if k == "ratio" else
                   f"{v:>12.1f}")
    lines.append("  ".join(cells))
  return "\n".join(lines)
