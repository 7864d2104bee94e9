"""T3 baseline, the slow tier: a short training of each pretraining mode on a fixed batch."""

import jax
import numpy as np
import pytest

from cttp_jax.models import t3_pretrainer
from cttp_jax.training import sharding as sharding_lib
from cttp_jax.training import state as state_lib
from cttp_jax.training import t3 as t3_training
from tests.cttp_jax.models.test_t3 import B, BATCH, CFG, EMBED, _config

pytestmark = pytest.mark.slow


def _fixed_batch_run(mode, num_steps=8):
  """num_steps of the compiled T3 step on BATCH: (params0, state, logged losses)."""
  config = _config(mode=mode, pose_hidden_dims=(32,))
  config.optim.learning_rate, config.optim.schedule = 3e-3, 'constant'
  pretrainer = t3_pretrainer.make_pretrainer(config)
  tx = state_lib.make_optimizer(config, num_steps)
  pose_stats = t3_pretrainer.pose_statistics(BATCH['pose'])
  mesh = sharding_lib.make_mesh()
  replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
  state = t3_training.state_initializer(pretrainer, tx, config, pose_stats)()
  params0 = jax.tree.map(np.asarray, state.params)
  state = jax.device_put(state, replicated)  # As the training loop does.
  step = t3_training.compile_step(pretrainer, tx, config, mesh)
  batch = sharding_lib.shard_batch(BATCH, mesh, t3_pretrainer.batch_keys(pretrainer))
  assert 'finger' not in batch
  losses = []
  for _ in range(num_steps):
    state, metrics = step(state, batch)
    assert not bool(metrics['nonfinite'])
    losses.append(float(metrics['loss']))
  assert int(state.step) == num_steps and step._cache_size() == 1  # pylint: disable=protected-access
  return pretrainer, params0, state, losses


@pytest.mark.parametrize('mode', t3_pretrainer.MODES)
def test_pretraining_lowers_the_loss(mode):
  pretrainer, params0, state, seen = _fixed_batch_run(mode)
  batch = {k: BATCH[k] for k in t3_pretrainer.batch_keys(pretrainer)}
  if mode == 'mae':
    assert set(params0) == {'backbone', 'decoder_bubble', 'decoder_gelslim'}
    # MAE masks differ per step: compare before/after under one fixed mask.
    loss_fn = jax.jit(lambda p, r: t3_pretrainer.pretrain_loss(
        pretrainer, p, batch, r, (state.pose_mean, state.pose_std)))
    eval_rng = jax.random.key(7, impl='rbg')
    loss0, metrics0 = loss_fn(params0, eval_rng)
    assert float(metrics0['loss_bubble']) > 0 and float(metrics0['loss_gelslim']) > 0
    loss1, _ = loss_fn(state.params, eval_rng)
  else:
    # No randomness: the loss logged at step i is the loss of the step-i params.
    loss0, loss1 = seen[0], seen[-1]
    if mode == 'class':
      np.testing.assert_allclose(loss0, np.log(12), rtol=1e-5)  # zero-init head
  assert float(loss1) < 0.9 * float(loss0), (mode, float(loss0), float(loss1))
  if mode == 'pose':  # The state carries the standardisation it trained with.
    np.testing.assert_allclose(state.pose_mean, BATCH['pose'].mean(0), rtol=1e-5)
    np.testing.assert_allclose(state.pose_std, BATCH['pose'].std(0), rtol=1e-5)
  # The backbone drops straight into T3Model for evaluation.
  h, _ = EMBED['gelslim']({'params': state.params['backbone']}, BATCH['gelslim'])
  assert h.shape == (B, CFG.embed_dim) and np.all(np.isfinite(np.asarray(h)))
