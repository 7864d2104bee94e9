"""How a step runs on the devices: one `data` mesh axis, the state replicated, the batch split.

    mesh = sharding.make_mesh()
    step_fn = sharding.jit_step(step, mesh)          # (state, batch) -> (state, metrics)
    state, metrics = step_fn(state, sharding.shard_batch(host_batch, mesh, keys))

Under jit a loss over the batch sees the *global* batch (every device, every
host), so a contrastive loss's negatives and BatchNorm's statistics come from
all of it. Every trainer compiles its step here (CTTP's, the T3 baseline's);
seeds trained together stack a seed axis in front (cttp_jax/training/seeds.py).
"""

from __future__ import annotations

from typing import Callable, Mapping

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

DATA_AXIS = "data"


def make_mesh(devices=None) -> Mesh:
  """A one-axis (`data`) mesh over `devices` (default: all of them)."""
  devices = jax.devices() if devices is None else devices
  return Mesh(np.asarray(devices), (DATA_AXIS,))


def check_batch_divides(global_batch_size: int, mesh: Mesh) -> None:
  """Raises ValueError unless every device of `mesh` gets the same share of the batch."""
  n = mesh.devices.size
  if global_batch_size % n:
    raise ValueError(f"global batch size {global_batch_size} is not divisible by the "
                     f"{n} devices of the mesh; choose a multiple of {n}")


def shard_batch(batch: Mapping[str, np.ndarray], mesh: Mesh, keys) -> dict[str, jax.Array]:
  """This process's slice of the global batch -> global arrays sharded on `data`."""
  sharding = NamedSharding(mesh, P(DATA_AXIS))
  return {k: jax.make_array_from_process_local_data(sharding, np.asarray(batch[k]))
          for k in keys}


def jit_step(step: Callable, mesh: Mesh):
  """jit(step) with the state replicated, the batch sharded and the state donated.

  Under jit a loss over the batch sees the *global* batch (every device, every host).
  """
  replicated = NamedSharding(mesh, P())
  return jax.jit(step, in_shardings=(replicated, NamedSharding(mesh, P(DATA_AXIS))),
                 out_shardings=(replicated, replicated), donate_argnums=0)
