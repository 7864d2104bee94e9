"""The NaN guard: no NaN/inf ever reaches parameters or checkpoints.

Inside the compiled step, `keep_if_finite` keeps the old state whenever the
loss or the gradients are NaN/inf and flags the step (metrics['nonfinite']);
on the host, the loop reads the flags of every step before it logs or saves
(`first_nonfinite`) and stops with TrainingDiverged (`diverged` says why),
so the last good checkpoint stays. Every trainer's step uses it.
"""

from __future__ import annotations

from typing import Mapping

import jax
import jax.numpy as jnp

from cttp_jax.rundir import checkpointing


class TrainingDiverged(RuntimeError):
  """The loss or the gradients became NaN/inf; the last good checkpoint is kept."""


def keep_if_finite(new_state, state, loss, grad_norm):
  """(new_state, or the old state where loss or gradients are NaN/inf; nonfinite flag).

  The whole state is kept, step included, so no NaN ever reaches parameters
  or checkpoints.
  """
  finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
  kept = jax.tree.map(lambda new, old: jnp.where(finite, new, old), new_state, state)
  return kept, jnp.logical_not(finite)


def first_nonfinite(host: list[dict[str, float]]) -> dict[str, float] | None:
  """The first of the steps' host metrics that saw a NaN/inf, or None."""
  return next((m for m in host if m["nonfinite"]), None)


def diverged(bad: Mapping[str, float], upto_step: int, last_saved: int, workdir: str) -> str:
  """TrainingDiverged's message: the loss seen, and the checkpoint kept."""
  return (f"loss or gradients became NaN/inf (loss={bad['loss']}) before step {upto_step}; "
          f"training stopped. The last good checkpoint (step {last_saved}) is kept in "
          f"{checkpointing.checkpoint_dir(workdir)}.")
