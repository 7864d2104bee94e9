"""Evaluation during training: the figures of learning curves, logged beside the loss.

The trainer's eval hook (loop.EvalHook) built from config.train_evals; the
evaluators it runs are cttp_jax/evaluation/'s. It lives with the trainers
rather than in evaluation/ so that the evaluation never imports the loop.
"""

from __future__ import annotations

import ml_collections

from cttp_jax import inference
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.evaluation import registry
from cttp_jax.models import cttp as cttp_lib
from cttp_jax.training import loop


def enabled(config: ml_collections.ConfigDict) -> bool:
  """Whether the config asks for learning-curve evals (config.train_evals.names)."""
  return bool(config.get("train_evals") and config.train_evals.names)


def periodic_evals(config: ml_collections.ConfigDict, ds: dataset_lib.PairedDataset,
                   model: cttp_lib.CTTPModel, num_steps: int) -> loop.EvalHook:
  """An eval hook running the evaluators config.train_evals.names (entries of
  config.evals) at every logged step (or at config.train_evals.num_points of them,
  evenly spaced over the `num_steps`), on the first config.train_evals.max_examples rows of each split
  they read (config.train_evals.split_map: read validation rows in place of the
  unseen-grasps test split), with the current state's encoder; their flat figures (registry.summarise)
  are logged as `eval/<figure>` beside the training metrics, for learning curves."""
  evals = registry.select(config.evals, config.train_evals.names)
  registry.check(evals)  # Before training starts.

  points = config.train_evals.get("num_points", 0)
  every = config.train.log_every_steps

  def hook(step, state):
    # With num_points, only at the log steps that cross one of `points` evenly
    # spaced marks (and the last step), so the curves cost the same whatever the length.
    if points and step != num_steps and (step * points) // num_steps == (
        max(step - every, 0) * points) // num_steps:
      return {}
    encoder = inference.from_state(model, state, config)
    results = registry.run_evals(encoder, ds, evals, batch_size=config.eval_batch_size,
                                 max_examples=config.train_evals.max_examples,
                                 split_map=dict(config.train_evals.get("split_map", {})))
    return {f"eval/{k}": v for k, v in registry.summarise(results).items()}

  return hook
