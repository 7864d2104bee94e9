r"""The allocator setting's cost and gain: one command under several mimalloc purge delays.

  python benchmarks/allocator.py --delays=-1,0,250 -- \
      cttp-sweep --preset demo --batch-sizes 128,256 --seeds 42 --data-dir DATA --workdir {workdir}

Runs the command once per MIMALLOC_PURGE_DELAY value (milliseconds mimalloc waits
before it hands freed memory back to the kernel; -1: never, the old default of
cttp_jax/runtime.py), one after the other, each in a fresh `{workdir}`, and prints
per delay the wall time, the peak resident memory of the command (os.wait4's
ru_maxrss: the re-executed process keeps its PID), the system time and the minor
page faults, with the ratio of each wall time to the first delay's. The figures
the command wrote (sweep_results.json's per_run, if any) are compared between
delays: an allocator must not change a number. docs/performance.md has the results.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_util  # pylint: disable=g-import-not-at-top,wrong-import-position


def _children(pid: int) -> list[int]:
  out = []
  try:
    for tid in os.listdir(f"/proc/{pid}/task"):
      with open(f"/proc/{pid}/task/{tid}/children") as f:
        out += [int(c) for c in f.read().split()]
  except OSError:
    pass
  return out


def tree_rss_mb(pid: int) -> float:
  """Resident memory of `pid` and all its descendants together (worker processes of
  --jobs count), from /proc."""
  total, todo = 0, [pid]
  while todo:
    p = todo.pop()
    try:
      with open(f"/proc/{p}/statm") as f:
        total += int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
      continue
    todo += _children(p)
  return total / 2**20


def run_once(command: list[str], delay: str | None, workdir: str) -> dict:
  """Runs `command` (MIMALLOC_PURGE_DELAY=delay unless None); wall time, ru_maxrss of
  the command's largest process, and the sampled peak of its whole process tree."""
  env = dict(os.environ)
  if delay is not None:
    env["MIMALLOC_PURGE_DELAY"] = delay
  argv = [a.replace("{workdir}", workdir) for a in command]
  start = time.perf_counter()
  proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
  tree_peak = 0.0
  while True:
    pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
    if pid:
      break
    tree_peak = max(tree_peak, tree_rss_mb(proc.pid))
    time.sleep(0.2)
  wall = time.perf_counter() - start
  if os.waitstatus_to_exitcode(status) != 0:
    raise SystemExit(f"allocator: {' '.join(argv)} failed under MIMALLOC_PURGE_DELAY={delay}")
  results = os.path.join(workdir, "sweep_results.json")
  figures = None
  if os.path.exists(results):
    with open(results) as f:
      figures = json.load(f).get("per_run")
  return {"delay_ms": delay, "wall_s": round(wall, 1), "peak_rss_mb": round(usage.ru_maxrss / 1024),
          "tree_peak_mb": round(tree_peak),
          "sys_s": round(usage.ru_stime, 1), "minor_faults": usage.ru_minflt, "figures": figures}


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--delays", default="-1,0,250",
                      help="comma-separated MIMALLOC_PURGE_DELAY values; the first is the reference")
  parser.add_argument("command", nargs=argparse.REMAINDER, help="-- then the command ({workdir})")
  args = parser.parse_args(argv)
  command = args.command[1:] if args.command[:1] == ["--"] else args.command
  if not command:
    parser.error("give the command after --")
  print(json.dumps({"machine": bench_util.machine_info(), "load_before": os.getloadavg(),
                    "command": command}))
  rows = []
  for delay in args.delays.split(","):
    workdir = tempfile.mkdtemp(prefix=f"alloc_{delay}_")
    try:
      rows.append(run_once(command, delay, workdir))
    finally:
      shutil.rmtree(workdir, ignore_errors=True)
    print(json.dumps({k: v for k, v in rows[-1].items() if k != "figures"}), flush=True)
  ref = rows[0]
  print(f"\n{bench_util.machine_info()['described']}")
  print("| MIMALLOC_PURGE_DELAY (ms) | wall (s) | x reference | peak RSS (MB) | "
        "process tree peak (MB) | system (s) | minor faults | figures as reference |")
  print("|---|---|---|---|---|---|---|---|")
  for r in rows:
    same = "n/a" if r["figures"] is None else ("same" if r["figures"] == ref["figures"] else "DIFFER")
    print(f"| {r['delay_ms']} | {r['wall_s']} | {ref['wall_s'] / r['wall_s']:.2f} | "
          f"{r['peak_rss_mb']} | {r['tree_peak_mb']} | {r['sys_s']} | {r['minor_faults']:,} | "
          f"{same} |")


if __name__ == "__main__":
  main()
