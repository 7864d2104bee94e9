"""Kill a training command midway with SIGKILL, then rerun it to completion (the
resume tests of tests/test_train.py and tests/test_t3_train.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def kill_midway_and_resume(cmd: list[str], workdir: str, kill_at_step: int, steps: int) -> None:
  """Runs `cmd`, SIGKILLs it once its checkpoint `kill_at_step` exists, checks that it
  died before `steps`, then reruns it to the end (it must resume from its checkpoint)."""
  proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
  ckpt = os.path.join(workdir, "checkpoints", str(kill_at_step))
  deadline = time.time() + 300
  while not os.path.isdir(ckpt) and time.time() < deadline and proc.poll() is None:
    time.sleep(0.005)
  proc.send_signal(signal.SIGKILL)
  proc.wait()
  saved = sorted(int(d) for d in os.listdir(os.path.join(workdir, "checkpoints")) if d.isdigit())
  assert saved and saved[-1] < steps, f"the run was not killed midway: {saved}"
  subprocess.run(cmd, cwd=REPO, check=True, capture_output=True, timeout=600)
