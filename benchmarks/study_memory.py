r"""Resident memory of a study's runs, phase by phase, in one process (as cttp-sweep runs them).

  python benchmarks/study_memory.py --data-dir DATA/synthetic_touch/xlarge/2.0.0 \
      --steps 12 --runs 128,256,authors:128
  python benchmarks/study_memory.py --build demo          # the data build, in-process or not

Runs: the main preset's runs (experiments/sweep/config.py `main`), each trained for
`--steps` steps (the step's memory does not grow with the steps) and evaluated with the
preset's evaluators and BatchNorm modes, one after the other in one process, the way
the sweep does. "name:batch" is a run of the preset's arm `name` (authors: the authors'
setting). The sequence runs twice, each in a fresh process: once as the sweep does it
(`common.release_compiled` after each batch size's runs: here after each run) and once
keeping the compiled programs (the reference: the code before it). A thread samples the
process's resident memory every 0.1 s; printed per phase (train / evaluate per run, and
after each), the peak of each mode and their ratio.

--build CONFIG builds the simulated dataset CONFIG twice into temporary directories,
in this process (the reference) and through `common.ensure_dataset` (a child
process), and prints the resident memory this process holds after each.
docs/performance.md has the results.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import bench_util  # pylint: disable=g-import-not-at-top,wrong-import-position

MODES = ("release", "keep")  # The code's way, then the reference.


def _rss_mb() -> float:
  with open("/proc/self/status") as f:
    return int(f.read().split("VmRSS:")[1].split()[0]) / 1024


class _Sampler:
  """Peak resident memory per named phase, sampled in a thread."""

  def __init__(self):
    self.phase, self.peaks = "start", {}
    threading.Thread(target=self._run, daemon=True).start()

  def _run(self):
    while True:
      self.peaks[self.phase] = max(self.peaks.get(self.phase, 0.0), _rss_mb())
      time.sleep(0.1)

  def enter(self, phase: str) -> None:
    time.sleep(0.2)  # The previous phase's last samples.
    self.phase = phase


def _worker(args) -> None:
  """One mode's sequence of runs; prints its per-phase peaks as one JSON line."""
  from cttp_jax import runtime  # pylint: disable=g-import-not-at-top
  runtime.setup()
  from cttp_jax.data import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  from experiments import common  # pylint: disable=g-import-not-at-top
  from experiments.sweep import run as sweep_run  # pylint: disable=g-import-not-at-top
  if args.worker == "keep":
    common.release_compiled = lambda: None
  sampler = _Sampler()
  sweep = common.load_preset("sweep", "main", "study_memory")
  ds = dataset_lib.open_dataset(args.data_dir)
  for i, spec in enumerate(args.runs.split(",")):
    arm, _, batch = spec.rpartition(":")
    study = sweep
    if arm:
      _, train_config, schedule, _ = next(a for a in sweep.arms if a[0] == arm)
      study = sweep_run.arm_sweep(sweep, train_config, schedule)
    config = sweep_run.run_config(study, ds.directory, int(batch), 42, ds.num_examples("train"))
    config.train.num_examples = int(batch) * args.steps
    config.train.checkpoint_every_steps = args.steps
    config.train_evals.num_points = 2
    run_dir = os.path.join(args.workdir, f"{i}_{arm or 'best'}_bs{batch}")
    sampler.enter(f"{i} train {spec}")
    common.train_run(config, run_dir)
    sampler.enter(f"{i} evaluate {spec}")
    common.evaluate_run(run_dir, ds, config, bn_modes=study.bn_modes,
                        other_mode_evals=study.other_mode_evals,
                        evals=sweep_run.sweep_evals(study, config))
    common.release_compiled()  # As the sweep does after each batch size's runs.
    sampler.enter(f"{i} after {spec}")
  sampler.enter("end")
  print("PEAKS " + json.dumps(sampler.peaks), flush=True)


def _build(config: str) -> None:
  from cttp_jax import runtime  # pylint: disable=g-import-not-at-top
  runtime.setup()
  from experiments import common  # pylint: disable=g-import-not-at-top
  start = _rss_mb()
  with tempfile.TemporaryDirectory() as here, tempfile.TemporaryDirectory() as child:
    common._build_dataset(config, here, None, queue.SimpleQueue())  # pylint: disable=protected-access
    in_process = _rss_mb()
    common.ensure_dataset(None, child, config)
    after_child = _rss_mb()
  print(f"resident memory of this process (MB): at start {start:.0f}; after building {config} "
        f"in this process {in_process:.0f}; after a second build through ensure_dataset "
        f"(child process) {after_child:.0f}")
  print("(the second figure includes the first build's memory, which is never handed back: "
        "the child's build added {:.0f} MB)".format(after_child - in_process))


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--data-dir", help="a built dataset (the runs' data)")
  parser.add_argument("--runs", default="128,256,authors:128")
  parser.add_argument("--steps", type=int, default=12)
  parser.add_argument("--build", help="measure the data build of this config instead")
  parser.add_argument("--worker", help=argparse.SUPPRESS)
  parser.add_argument("--workdir", help=argparse.SUPPRESS)
  args = parser.parse_args()
  if args.worker:
    return _worker(args)
  print(json.dumps(bench_util.machine_info()))
  if args.build:
    return _build(args.build)
  if not args.data_dir:
    parser.error("--data-dir: needed for the runs (or --build CONFIG)")
  peaks = {}
  for mode in MODES:
    with tempfile.TemporaryDirectory() as workdir:
      out = subprocess.run([sys.executable, __file__, "--worker", mode, "--workdir", workdir,
                            "--data-dir", args.data_dir, "--runs", args.runs,
                            "--steps", str(args.steps)], check=True, text=True,
                           stdout=subprocess.PIPE).stdout
    peaks[mode] = json.loads(next(l for l in out.splitlines() if l.startswith("PEAKS "))[6:])
  print(f"\npeak resident memory (MB) by phase, {args.steps} steps a run:")
  print(f"{'phase':32s} {'release (now)':>14s} {'keep (before)':>14s} {'ratio':>6s}")
  for phase in peaks["keep"]:
    now, before = peaks["release"].get(phase, float("nan")), peaks["keep"][phase]
    print(f"{phase:32s} {now:14.0f} {before:14.0f} {now / before:6.2f}")
  now, before = max(peaks["release"].values()), max(peaks["keep"].values())
  print(f"{'peak of the process':32s} {now:14.0f} {before:14.0f} {now / before:6.2f}")


if __name__ == "__main__":
  main()
