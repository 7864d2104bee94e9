"""GradCache: the exact gradient of a loss over M embeddings, the encoder run in chunks.

Gao et al. 2021, "Scaling Deep Contrastive Learning Batch Size under Memory
Limited Setup". A contrastive loss couples every example of the batch, but
only through the embeddings z, so its gradient splits in two:

  1. embed every chunk of c examples, without gradients (BatchNorm normalises
     each chunk, per sensor, with that chunk's statistics; the running
     statistics are updated chunk after chunk);
  2. take the gradient of the loss with respect to all M embeddings (and to
     the parameters the loss reads directly: temperature, logit bias);
  3. re-run each chunk under `jax.vjp` and pull its part of that gradient back
     to the parameters; the sum is the gradient of the full loss.

With the chunks in a while loop (`scan`), activations are held for one chunk
at a time, so memory grows with c, not M: a large contrastive batch at a fixed
BatchNorm batch. Unrolled (the CPU default, `resolve_loop`), the result is the
same and faster on XLA CPU, but without the memory saving. The result equals a
plain step whose BatchNorm is computed per chunk (tests/cttp_jax/training/test_gradcache.py).

Chunk i holds rows i, i + n, i + 2n, ... (n = M / c chunks). A batch sharded
over D devices lies in contiguous blocks, so every chunk then takes c / D rows
from each device, and which rows form a chunk does not depend on D.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

# embed(params, batch_stats, inputs of one chunk) -> (z of the chunk, new batch_stats)
EmbedFn = Callable[[Any, Any, Any], tuple[jax.Array, Any]]
# loss(params, z of the whole batch) -> (loss, aux)
LossFn = Callable[[Any, jax.Array], tuple[jax.Array, Any]]


def check_chunk_size(chunk_size, batch_size: int, num_devices: int = 1) -> None:
  """Raises ValueError naming config.train.chunk_size unless it is 0 (off) or a
  divisor of the batch that every device's share divides."""
  if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 0:
    raise ValueError(f"config.train.chunk_size must be an integer >= 0 (0: off), got {chunk_size!r}")
  if chunk_size and batch_size % chunk_size:
    raise ValueError(f"config.train.chunk_size {chunk_size} does not divide the global batch "
                     f"size {batch_size}")
  if chunk_size and chunk_size % num_devices:
    raise ValueError(f"config.train.chunk_size {chunk_size} is not divisible by the "
                     f"{num_devices} devices of the mesh; choose a multiple of {num_devices}")


def split_chunks(x: jax.Array, num_chunks: int) -> jax.Array:
  """[M, ...] -> [num_chunks, M / num_chunks, ...]; chunk i is rows i::num_chunks."""
  return jnp.swapaxes(x.reshape((x.shape[0] // num_chunks, num_chunks) + x.shape[1:]), 0, 1)


def join_chunks(x: jax.Array) -> jax.Array:
  """The inverse of `split_chunks`: back to the batch's row order."""
  return jnp.swapaxes(x, 0, 1).reshape((-1,) + x.shape[2:])


LOOPS = ("auto", "scan", "unroll")


def resolve_loop(loop: str) -> str:
  """'auto': 'unroll' on the CPU, 'scan' elsewhere (config.train.chunk_loop).

  'scan' runs the chunks in a while loop, so XLA holds one chunk's activations
  at a time: memory grows with c, not M. XLA CPU runs the convolutions of a
  while-loop body about 17x slower than outside one (docs/performance.md), so
  on the CPU the chunks are unrolled: as fast as a plain step plus one forward
  pass, but XLA then plans memory for all of them at once (no saving).
  """
  if loop not in LOOPS:
    raise ValueError(f"config.train.chunk_loop must be one of {LOOPS}, got {loop!r}")
  if loop == "auto":
    return "unroll" if jax.default_backend() == "cpu" else "scan"
  return loop


def _scan_chunks(embed, loss, params, batch_stats, chunks, num_chunks):
  def forward(stats, chunk):
    z, stats = embed(params, stats, chunk)
    return stats, z

  new_stats, z = jax.lax.scan(forward, batch_stats, chunks)
  z = jax.lax.stop_gradient(join_chunks(z))
  (value, aux), (grads, grad_z) = jax.value_and_grad(loss, argnums=(0, 1), has_aux=True)(params, z)

  def backward(total, chunk_and_grad):
    chunk, grad_chunk = chunk_and_grad
    # In training BatchNorm reads only the chunk's own statistics, so the running
    # statistics passed in do not change the output (their update is discarded).
    _, pull_back, _ = jax.vjp(lambda p: embed(p, batch_stats, chunk), params, has_aux=True)
    return jax.tree.map(jnp.add, total, pull_back(grad_chunk)[0]), None

  grads, _ = jax.lax.scan(backward, grads, (chunks, split_chunks(grad_z, num_chunks)))
  return (value, aux, z, new_stats), grads


def _unrolled_chunks(embed, loss, params, batch_stats, chunks, num_chunks):
  take = lambda tree, i: jax.tree.map(lambda x: x[i], tree)
  new_stats, z_chunks = batch_stats, []
  for i in range(num_chunks):
    z_i, new_stats = embed(params, new_stats, take(chunks, i))
    z_chunks.append(z_i)
  z = jax.lax.stop_gradient(join_chunks(jnp.stack(z_chunks)))
  (value, aux), (grads, grad_z) = jax.value_and_grad(loss, argnums=(0, 1), has_aux=True)(params, z)
  grad_chunks = split_chunks(grad_z, num_chunks)
  for i in range(num_chunks):
    _, pull_back, _ = jax.vjp(lambda p, i=i: embed(p, batch_stats, take(chunks, i)), params,
                              has_aux=True)
    grads = jax.tree.map(jnp.add, grads, pull_back(grad_chunks[i])[0])
  return (value, aux, z, new_stats), grads


def value_and_grad(embed: EmbedFn, loss: LossFn, params, batch_stats, inputs, chunk_size: int,
                   loop: str = "auto"):
  """((loss, aux, z, new batch_stats), gradient w.r.t. params) of loss(params, z) with
  z the embeddings of `inputs` (a pytree of [M, ...] arrays) computed `chunk_size` rows
  at a time, the chunks in a while loop or unrolled (`resolve_loop`). z is [M, ...] in
  the inputs' row order."""
  batch_size = jax.tree.leaves(inputs)[0].shape[0]
  check_chunk_size(chunk_size, batch_size)
  num_chunks = batch_size // chunk_size
  chunks = jax.tree.map(lambda x: split_chunks(x, num_chunks), inputs)
  run = _scan_chunks if resolve_loop(loop) == "scan" else _unrolled_chunks
  return run(embed, loss, params, batch_stats, chunks, num_chunks)
