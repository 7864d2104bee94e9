"""README's "Step by step" run in order at tiny scale (the slow tier): the demo data and
configs replaced by the tiny ones, a few steps each."""

from __future__ import annotations

import os
import re
import subprocess

import pytest

from tests.repo.test_readme_commands import REPO, REPO_DIRS, _script, segments

pytestmark = pytest.mark.slow


# README Step-by-step commands not run here, and why (each has its own tiny test).
NOT_RUN = {
    "pip": "installs; its extras are checked by the fast test",
    "jupyter": "interactive; the notebook runs in tests/cttp_jax/cli/test_evaluate_slow.py",
    "cttp-baselines": "tests/experiments/baselines/test_baselines_slow.py runs its tiny preset",
    "cttp-scaling": "tests/experiments/scaling/test_scaling_slow.py runs its tiny preset",
    "cttp-sweep": "tests/experiments/sweep/test_sweep.py runs its tiny preset against a golden",
    "cttp-sensors": "tests/experiments/sensor_count/test_sensor_count_slow.py runs its tiny preset",
}


# Few steps: the tiny runs train on this many examples (batch 16: 3 steps).
_EXAMPLES = {"cttp-train": "--config.train.num_examples=48",
             "cttp-t3-train": "--config.train.num_steps=2"}


def step_by_step() -> list[str]:
  with open(os.path.join(REPO, "README.md")) as f:
    text = f.read()
  section = text.split("## Step by step", 1)[1].split("\n## ", 1)[0]
  body = re.search(r"```bash\n(.*?)```", section, flags=re.S).group(1)
  return [line for line in body.splitlines() if line.strip()]


def at_tiny_scale(tokens: list[str]) -> list[str]:
  """A Step-by-step command at the tiny scale: demo data and configs -> tiny, few steps."""
  out = []
  for token in tokens:
    token = re.sub(r"\bdemo3\b", "tiny3", token)
    token = re.sub(r"\bdemo\b", "tiny", token)
    if token.startswith("cttp_jax/configs/tiny.py:batch_size=256"):
      token = token.replace("batch_size=256", "batch_size=32")
    if token.startswith(REPO_DIRS):  # The README runs in the clone; this test elsewhere.
      token = os.path.join(REPO, token)
    out.append(token)
  if out[0] in _EXAMPLES:
    out.append(_EXAMPLES[out[0]])
  return out


def test_step_by_step_runs_at_tiny_scale(tmp_path):
  """Each Step-by-step line in order, in one directory, as a subprocess: the demo dataset
  and configs replaced by the tiny ones (tiny3 for demo3), training a few steps; FRAMES is
  a raw .pt tree of the tiny simulator. Lines of NOT_RUN are left out."""
  env = dict(os.environ, PWD=str(tmp_path))
  subprocess.run(_script(["cttp-data", "simulate-raw", "--config", "tiny", "--out", "FRAMES",
                          "--tools", "pattern_32", "--grasps", "2"]), cwd=tmp_path, check=True,
                 capture_output=True, env=env)
  ran = []
  for line in step_by_step():
    for tokens in segments(line):
      if tokens[0] in NOT_RUN:
        continue
      tiny = at_tiny_scale(tokens)
      result = subprocess.run(_script(tiny), cwd=tmp_path, capture_output=True, text=True, env=env,
                              timeout=600)
      assert result.returncode == 0, (f"{' '.join(tiny)} (README: {line}):\n"
                                      f"{result.stdout[-2000:]}\n{result.stderr[-3000:]}")
      ran.append(tiny[0])
  for name in ("cttp-data", "cttp-train", "cttp-eval", "cttp-t3-train", "cttp-embed",
               "cttp-export"):
    assert name in ran, name
  assert os.path.exists(tmp_path / "runs" / "tiny" / "eval" / "results.json")
  assert os.path.exists(tmp_path / "emb.npz") and os.path.exists(tmp_path / "encoder.pt")
  assert os.path.exists(tmp_path / "release")
