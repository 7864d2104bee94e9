"""Kill a training command midway with SIGKILL, then rerun it to completion (the
resume tests of tests/cttp_jax/training/test_cttp_slow.py and test_t3_slow.py)."""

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


def final_variables(workdir: str, collections=("params",)) -> dict:
  """A finished CTTP run's variables of `collections`, flat: {path: numpy array}."""
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from cttp_jax import inference  # pylint: disable=g-import-not-at-top
  variables = inference.load_run(workdir).variables
  tree = {c: variables[c] for c in collections}
  return {jax.tree_util.keystr(k): np.asarray(v)
          for k, v in jax.tree_util.tree_flatten_with_path(tree)[0]}
