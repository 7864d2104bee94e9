r"""The CPU benchmark suite in one command (a few minutes on 2 cores).

  python benchmarks/run_cpu_suite.py                 # everything
  python benchmarks/run_cpu_suite.py --quick         # one round per variant
  python benchmarks/run_cpu_suite.py --json out.json

1. train step, demo config (ResNet-18 w16, 32x32, batch 64) and the reference
   preset's (the same model at batch 128): our default (jax) against three
   PyTorch peers: channels_last as PyTorch ships (torch-cl), with mimalloc
   preloaded (the tuned peer, torch-cl-mimalloc) and with CPU bf16 autocast on
   top (torch-cl-mimalloc-bf16);
2. train step, ResNet-50 at 128x128, batch 16: jax and the same three peers;
3. input pipeline (demo dataset, cache on and off) against the demo step rate;
4. simulator: `cttp-data simulate --config full --grasps 10`.
Ends with the JAX-to-PyTorch ratios (pairs/s over each peer's), the one the
issue targets being JAX over the tuned peer (torch-cl-mimalloc).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time

os.environ.setdefault("TQDM_DISABLE", "1")  # No progress bars in the report.
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import bench_util  # pylint: disable=g-import-not-at-top
import input_pipeline  # pylint: disable=g-import-not-at-top
import train_step  # pylint: disable=g-import-not-at-top


def simulator(grasps: int) -> dict:
  cmd = [sys.executable, "-m", "data_prep.cli", "simulate", "--config", "full",
         "--grasps", str(grasps)]
  proc = subprocess.run(cmd, capture_output=True, text=True, cwd=os.path.dirname(HERE))
  m = re.search(r"(\d+) pairs in ([\d.]+) s -> (\d+) pairs/s wall, (\d+) pairs/s per core",
                proc.stdout)
  if proc.returncode or not m:
    return {"error": proc.stderr[-500:] or proc.stdout[-500:]}
  return {"pairs": int(m.group(1)), "wall_s": float(m.group(2)),
          "pairs_per_s_wall": int(m.group(3)), "pairs_per_s_per_core": int(m.group(4))}


def rate(table: list[dict], variant: str) -> float | None:
  return next((r["pairs_per_s"] for r in table if r["variant"] == variant), None)


def main(argv=None) -> dict:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--quick", action="store_true", help="one round per variant")
  parser.add_argument("--data-dir", default="/tmp/ds_demo")
  parser.add_argument("--json", help="write all results here")
  args = parser.parse_args(argv)
  repeats = "1" if args.quick else "2"
  started = time.perf_counter()
  report = {"machine": bench_util.machine_info(), "load_start": os.getloadavg()}

  peers = "torch-cl,torch-cl-mimalloc,torch-cl-mimalloc-bf16"
  print("== 1. train step, demo", flush=True)
  report["demo"] = train_step.main(["--model", "demo", "--repeats", repeats, "--steps", "6",
                                    "--variants", f"jax,{peers}"])
  print("\n== 1b. train step, reference (the demo model at batch 128)", flush=True)
  report["reference"] = train_step.main(["--model", "reference", "--repeats", repeats,
                                         "--steps", "4", "--variants", f"jax,{peers}"])
  print("\n== 2. train step, ResNet-50 128x128 batch 16", flush=True)
  report["resnet50"] = train_step.main(["--model", "resnet50", "--image", "128", "--batch", "16",
                                        "--repeats", repeats, "--steps", "3", "--warmup", "1",
                                        "--variants", f"jax,{peers}"])
  print("\n== 3. input pipeline", flush=True)
  step_rate = rate(report["demo"], "jax")
  pipe_args = ["--data-dir", args.data_dir, "--build"]
  pipe_args += ["--step-pairs-per-s", f"{step_rate:.1f}"] if step_rate else []
  report["input_pipeline"] = input_pipeline.main(pipe_args)
  print("\n== 4. simulator", flush=True)
  report["simulator"] = simulator(10)
  print(json.dumps(report["simulator"]))

  report["load_end"] = os.getloadavg()
  report["minutes"] = (time.perf_counter() - started) / 60
  print(f"\n== summary ({report['machine']['cpu']}, {report['machine']['cores']} cores, "
        f"load {report['load_start'][0]:.2f} -> {report['load_end'][0]:.2f}, "
        f"{report['minutes']:.1f} min)")
  for name in ("demo", "reference", "resnet50"):
    jax_rate = rate(report[name], "jax")
    peers = {p: rate(report[name], p) for p in ("torch-cl", "torch-cl-mimalloc",
                                                 "torch-cl-mimalloc-bf16")}
    if jax_rate and all(peers.values()):
      print(f"  {name:<9} jax {jax_rate:7.1f} pairs/s | torch-cl {peers['torch-cl']:7.1f} "
            f"({jax_rate / peers['torch-cl']:.2f}) | +mimalloc, the tuned peer "
            f"{peers['torch-cl-mimalloc']:7.1f} (JAX/PyTorch = "
            f"{jax_rate / peers['torch-cl-mimalloc']:.2f}) | +bf16 autocast "
            f"{peers['torch-cl-mimalloc-bf16']:7.1f} ({jax_rate / peers['torch-cl-mimalloc-bf16']:.2f})")
  for row in report["input_pipeline"]:
    print(f"  pipeline cache={row['cache']!s:<5} {row['pairs_per_s']:7.0f} pairs/s "
          f"({row.get('headroom_vs_step', float('nan')):.1f}x the jax step)")
  sim = report["simulator"]
  if "pairs_per_s_per_core" in sim:
    print(f"  simulator {sim['pairs_per_s_per_core']} pairs/s per core "
          f"({sim['pairs_per_s_wall']} wall)")
  if args.json:
    with open(args.json, "w") as f:
      json.dump(report, f, indent=1)
  return report


if __name__ == "__main__":
  main()
