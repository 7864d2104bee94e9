"""GradCache, the slow tier: chunks against a plain step with BatchNorm per chunk (scanned,
and the sigmoid loss), and 8 devices against 1."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests import paths
from tests.cttp_jax.training.test_gradcache import check_chunks_against_the_per_chunk_reference

pytestmark = pytest.mark.slow
SCRIPTS = paths.SCRIPTS
REPO = paths.REPO


@pytest.mark.parametrize("loss_name,chunk_size,num_negatives,loop", [
    ("nt_xent", 4, 0, "scan"), ("sigmoid", 8, 3, "auto")])
def test_chunks_are_a_plain_step_with_batchnorm_per_chunk(loss_name, chunk_size, num_negatives,
                                                          loop):
  check_chunks_against_the_per_chunk_reference(loss_name, chunk_size, num_negatives, loop)


def test_eight_devices_match_one_device_with_chunks():
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=8",
             JAX_PLATFORMS="cpu")
  result = subprocess.run([sys.executable, os.path.join(SCRIPTS, "gradcache_multidevice_check.py")],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
  assert result.returncode == 0, result.stderr[-3000:]
  out = json.loads(result.stdout.strip().splitlines()[-1])
  assert out["loss_8"] == pytest.approx(out["loss_1"], rel=1e-5)
  assert out["grad_max_diff"] < 1e-5 * out["grad_max_abs"]
  assert out["batch_stats_max_diff"] < 1e-5
  assert out["nan_step_nonfinite"] and out["nan_step_unchanged"]
