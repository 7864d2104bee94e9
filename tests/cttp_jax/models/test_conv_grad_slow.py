"""conv_grad in a ResNet (the slow tier): dot weight gradients give the same gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cttp_jax.models import resnet

pytestmark = pytest.mark.slow


def test_resnet_with_dot_weight_grads_has_the_same_gradients():
  x = jax.random.normal(jax.random.key(0), (4, 16, 16, 3))
  kw = dict(width=4, small_input_stem=True, stage_sizes=(1, 1))
  nets = [resnet.make_resnet("resnet18", conv_weight_grad=g, **kw) for g in ("xla", "dots")]
  variables = nets[0].init(jax.random.key(1), x, train=False)

  def grads(net):
    f = lambda p: jnp.sum(net.apply({**variables, "params": p}, x, train=True,
                                    mutable=["batch_stats"])[0] ** 2)
    return jax.grad(f)(variables["params"])

  for a, b in zip(jax.tree.leaves(grads(nets[0])), jax.tree.leaves(grads(nets[1]))):
    np.testing.assert_allclose(a, b, rtol=2e-4, atol=1e-5)
