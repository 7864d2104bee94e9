"""Run with XLA_FLAGS=--xla_force_host_platform_device_count=8 (by
tests/cttp_jax/training/test_gradcache_slow.py).

The GradCache step (batch 16, chunks of 8, 4 random negatives per anchor) on a
mesh of 8 CPU devices against the same on 1 device: loss, gradients, running
statistics; then the compiled 8-device step on a batch holding a NaN keeps its
state. Prints JSON.
"""

import json

import jax
import numpy as np

from cttp_jax.configs import tiny
from cttp_jax.training import sharding as sharding_lib
from cttp_jax.training import state as state_lib
from cttp_jax.training import step as step_lib


def main():
  assert jax.device_count() == 8, jax.devices()
  config = tiny.get_config()
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, total_steps=10)
  state0 = jax.device_get(state_lib.init_state(model, tx, config))
  size = config.data.image_size
  batch = {s: np.random.default_rng(0).normal(size=(16, size, size, 3)).astype(np.float32)
           for s in model.sensors}
  options = {"num_negatives": 4, "chunk_size": 8}

  def grads_fn(state, batch):
    (loss, _, _, stats), grads = step_lib.loss_and_grads(
        state, batch, jax.random.key(1), model=model, loss_name="nt_xent", **options)
    return loss, grads, stats

  results = {}
  for n in (1, 8):
    mesh = sharding_lib.make_mesh(jax.devices()[:n])
    replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    state = jax.device_put(state0, replicated)
    sharded = sharding_lib.shard_batch(batch, mesh, model.sensors)
    results[n] = jax.device_get(jax.jit(grads_fn, in_shardings=(
        replicated, sharded["bubble"].sharding))(state, sharded))

  mesh = sharding_lib.make_mesh()
  step = step_lib.compile_step(model, tx, "nt_xent", mesh, **options)
  bad = dict(batch)
  bad["bubble"] = bad["bubble"].copy()
  bad["bubble"][3, 0, 0, 0] = np.nan
  state = jax.device_put(state0, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))
  new_state, metrics = step(state, sharding_lib.shard_batch(bad, mesh, model.sensors))
  unchanged = all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(jax.device_get(new_state)),
                                                       jax.tree.leaves(state0)))

  def max_diff(a, b):
    return max(float(np.max(np.abs(np.asarray(x) - np.asarray(y))))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

  print(json.dumps({
      "loss_1": float(results[1][0]), "loss_8": float(results[8][0]),
      "grad_max_diff": max_diff(results[1][1], results[8][1]),
      "grad_max_abs": max(float(np.max(np.abs(x))) for x in jax.tree.leaves(results[1][1])),
      "batch_stats_max_diff": max_diff(results[1][2], results[8][2]),
      "nan_step_nonfinite": bool(metrics["nonfinite"]), "nan_step_unchanged": unchanged,
  }))


if __name__ == "__main__":
  main()
