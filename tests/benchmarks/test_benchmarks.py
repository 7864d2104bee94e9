"""The benchmarks compare like with like (the train-step script runs: test_benchmarks_slow.py)."""

import os
import sys

import jax
import numpy as np
import pytest

from tests import paths

torch = pytest.importorskip("torch")  # The touch2touch / benchmarks extra.
sys.path.insert(0, os.path.join(paths.REPO, "benchmarks"))
import torch_reference  # pylint: disable=g-import-not-at-top,wrong-import-position
import train_step  # pylint: disable=g-import-not-at-top,wrong-import-position

from cttp_jax.training import state as state_lib


def _jax_parameter_count(spec):
  config = train_step.jax_config(spec, {})
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, total_steps=10)
  state = jax.eval_shape(lambda: state_lib.init_state(model, tx, config))
  return sum(int(np.prod(p.shape)) for p in jax.tree.leaves(state.params))


@pytest.mark.parametrize("model", ["demo", "resnet50"])
def test_torch_reference_is_our_model_parameter_for_parameter(model):
  spec = train_step.model_spec(model, None, None)
  reference = torch_reference.CTTP(dict(spec["encoder"]), spec["head_hidden_dim"],
                                   spec["head_out_dim"])
  torch_count = sum(p.numel() for p in reference.parameters())
  assert torch_count == _jax_parameter_count(spec)
  if model == "resnet50":  # torchvision's backbone + the 2048-2048-64 head, no biases.
    assert torch_count == 23_508_032 + 2048 * 2048 + 2048 * 64


def test_nt_xent_of_the_reference_matches_a_numpy_formula():
  rng = np.random.default_rng(0)
  za, zb = rng.normal(size=(2, 6, 5)).astype(np.float32)
  z = np.concatenate([za, zb])
  z /= np.linalg.norm(z, axis=1, keepdims=True)
  logits = z @ z.T / 0.5
  np.fill_diagonal(logits, -np.inf)
  partner = np.concatenate([np.arange(6, 12), np.arange(6)])
  log_softmax = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
  expected = -log_softmax[np.arange(12), partner].mean()
  got = torch_reference.nt_xent(torch.from_numpy(za), torch.from_numpy(zb), temperature=0.5)
  assert float(got) == pytest.approx(expected, rel=1e-5)
