"""Run with XLA_FLAGS=--xla_force_host_platform_device_count=8 (by
tests/cttp_jax/training/test_cttp_slow.py).

Compares one sharded train step (loss, gradients, updated parameters; the
step of two seeds trained together; a three-sensor step) on a
mesh of 8 CPU devices with the same step on a mesh of 1 device, and checks
that a global batch the device count does not divide is refused. Prints JSON.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np

from cttp_jax import losses
from cttp_jax.configs import tiny
from cttp_jax.configs import tiny3
from cttp_jax.models import cttp as cttp_lib
from cttp_jax.training import config_checks
from cttp_jax.training import seeds as seeds_lib
from cttp_jax.training import sharding as sharding_lib
from cttp_jax.training import state as state_lib
from cttp_jax.training import step as step_lib


def main():
  assert jax.device_count() == 8, jax.devices()
  config = tiny.get_config()
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, total_steps=10)
  state0 = jax.device_get(state_lib.init_state(model, tx, config))
  rng = np.random.default_rng(0)
  size = config.data.image_size
  batch = {s: rng.normal(size=(16, size, size, 3)).astype(np.float32) for s in model.sensors}

  def grads_fn(state, batch):
    def loss(params):
      out, _ = cttp_lib.apply_model(model, params, state.batch_stats, batch, train=True)
      z = cttp_lib.stack_embeddings(out["z"], model.sensors)
      return losses.contrastive_loss(config.loss.name, z, out["temperature"])
    return jax.grad(loss)(state.params)

  results = {}
  for n in (1, 8):
    mesh = sharding_lib.make_mesh(jax.devices()[:n])
    step = step_lib.compile_step(model, tx, config.loss.name, mesh)
    replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    state = jax.device_put(state0, replicated)
    sharded = sharding_lib.shard_batch(batch, mesh, model.sensors)
    grads = jax.jit(grads_fn, in_shardings=(replicated, sharded["bubble"].sharding))(
        state, sharded)
    new_state, metrics = step(state, sharded)
    results[n] = {"loss": float(metrics["loss"]), "grads": jax.device_get(grads),
                  "params": jax.device_get(new_state.params),
                  "batch_stats": jax.device_get(new_state.batch_stats)}

  # Two seeds trained together: their stacked state replicated, each batch sharded.
  states = [state0, jax.device_get(state_lib.init_state(model, tx, tiny.get_config("seed=43")))]
  other = {s: rng.normal(size=(16, size, size, 3)).astype(np.float32) for s in model.sensors}
  for n in (1, 8):
    mesh = sharding_lib.make_mesh(jax.devices()[:n])
    step = seeds_lib.jit_seeds_step(step_lib.make_step(model, tx, config.loss.name), mesh)
    new_state, _ = step(seeds_lib.stack_states(states, mesh),
                        seeds_lib.shard_seed_batches([batch, other], mesh, model.sensors),
                        np.ones(2, bool))
    results[n]["seeds"] = jax.device_get({"params": new_state.params,
                                          "batch_stats": new_state.batch_stats})

  def max_diff(a, b):
    return max(float(np.max(np.abs(np.asarray(x) - np.asarray(y))))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

  def max_abs(a):
    return max(float(np.max(np.abs(np.asarray(x)))) for x in jax.tree.leaves(a))

  # Three sensors, only two of their pairs aligned (the DIGIT as a bridge): the
  # per-sensor BatchNorm and the pair-restricted loss sharded as the rest.
  three = tiny3.get_config()
  three.loss.pairs = "bubble-digit,gelslim-digit"
  model3 = state_lib.create_model(three)
  tx3 = state_lib.make_optimizer(three, total_steps=10)
  state3 = jax.device_get(state_lib.init_state(model3, tx3, three))
  batch3 = {s: rng.normal(size=(16, size, size, 3)).astype(np.float32) for s in model3.sensors}
  for n in (1, 8):
    mesh = sharding_lib.make_mesh(jax.devices()[:n])
    step = step_lib.compile_step(model3, tx3, three.loss.name, mesh, **config_checks.step_options(three))
    state = jax.device_put(state3, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))
    new_state, metrics = step(state, sharding_lib.shard_batch(batch3, mesh, model3.sensors))
    results[n]["three"] = {"loss": float(metrics["loss"]),
                           "state": jax.device_get({"params": new_state.params,
                                                    "batch_stats": new_state.batch_stats})}

  # Pose-kernel negatives: the loss reads the batch's pose and finger, sharded too.
  kernel = tiny.get_config()
  kernel.loss.temperature, kernel.loss.pose_kernel_deg, kernel.loss.pose_kernel_mm = 0.1, 2.0, 1.5
  labelled = dict(batch, pose=rng.uniform(-5, 5, (16, 3)).astype(np.float32),
                  finger=rng.integers(0, 2, 16).astype(np.int32))
  keys = config_checks.batch_keys(kernel, model.sensors, ())
  for n in (1, 8):
    mesh = sharding_lib.make_mesh(jax.devices()[:n])
    step = step_lib.compile_step(model, tx, kernel.loss.name, mesh,
                                   **config_checks.step_options(kernel))
    state = jax.device_put(state0, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))
    new_state, metrics = step(state, sharding_lib.shard_batch(labelled, mesh, keys))
    results[n]["kernel"] = {"loss": float(metrics["loss"]), "params": jax.device_get(new_state.params)}

  try:
    sharding_lib.check_batch_divides(12, sharding_lib.make_mesh())
    refused = None
  except ValueError as e:
    refused = str(e)
  print(json.dumps({
      "loss_1": results[1]["loss"], "loss_8": results[8]["loss"],
      "grad_max_diff": max_diff(results[1]["grads"], results[8]["grads"]),
      "grad_max_abs": max_abs(results[1]["grads"]),
      "param_max_diff": max_diff(results[1]["params"], results[8]["params"]),
      "batch_stats_max_diff": max_diff(results[1]["batch_stats"], results[8]["batch_stats"]),
      "seeds_max_diff": max_diff(results[1]["seeds"], results[8]["seeds"]),
      # Seed 42 of the pair against the lone step of seed 42 on 8 devices.
      "seed_vs_lone_max_diff": max_diff(
          jax.tree.map(lambda x: x[0], results[8]["seeds"]),
          {"params": results[8]["params"], "batch_stats": results[8]["batch_stats"]}),
      "three_loss_1": results[1]["three"]["loss"], "three_loss_8": results[8]["three"]["loss"],
      "three_max_diff": max_diff(results[1]["three"]["state"], results[8]["three"]["state"]),
      "three_sensors": list(model3.sensors),
      "kernel_keys": list(keys), "kernel_loss_1": results[1]["kernel"]["loss"],
      "kernel_loss_8": results[8]["kernel"]["loss"],
      "kernel_max_diff": max_diff(results[1]["kernel"]["params"], results[8]["kernel"]["params"]),
      "refused": refused,
  }))


if __name__ == "__main__":
  main()
