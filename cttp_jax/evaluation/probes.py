"""Downstream heads on frozen features: tool-classification probe and pose MLP.

As the authors did (docs/paper_settings.md §2): the probe is logistic regression (one
linear layer, cross-entropy) trained with Adam 3e-4, batch 256, 20 epochs on
unstandardised features; the pose head is an MLP D -> 256 -> 256 -> 3
(y, z, theta) trained with MSE on standardised targets, one per finger.
This module fits and applies the heads; scoring them per direction (within
and across sensors, any K, with bootstrap intervals) is the linear_probe and
pose evaluators' (evaluators/linear_probe.py, evaluators/pose.py).

Training: one jitted epoch (lax.scan over batches) reused for every epoch
and every call of the same shapes. Shuffling is numpy-seeded and the last
partial batch is kept, with padded rows masked out of the loss (torch's
DataLoader default, drop_last=False). Deterministic given `seed`.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, Mapping, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from data_prep import pose as pose_lib
from cttp_jax.models.heads import MLPHead

POSE_AXES = pose_lib.POSE_FIELDS

Params = Any
Predict = Callable[[Params, Any], jax.Array]


# ---- Generic full-batch-epoch trainer ----

def _loss(kind: str, out, target, weight):
  if kind == 'xent':
    per_row = optax.softmax_cross_entropy_with_integer_labels(out, target)
  else:  # 'mse': mean over output dims, as torch's MSELoss.
    per_row = jnp.mean((out - target) ** 2, axis=-1)
  return jnp.sum(per_row * weight) / jnp.sum(weight)


@functools.partial(jax.jit, static_argnames=('module', 'loss_kind'))
def _epoch(module: nn.Module, loss_kind: str, params, opt_state, lr, x, target, batch_idx,
           batch_w):
  """One pass over [num_batches, batch_size] row indices; returns mean batch loss."""
  tx = optax.adam(lr)  # lr is traced, so one compile serves every learning rate.

  def step(carry, batch):
    params, opt_state = carry
    idx, w = batch
    grad_fn = jax.value_and_grad(
        lambda p: _loss(loss_kind, module.apply({'params': p}, x[idx]), target[idx], w))
    loss, grads = grad_fn(params)
    updates, opt_state = tx.update(grads, opt_state, params)
    return (optax.apply_updates(params, updates), opt_state), loss

  (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), (batch_idx, batch_w))
  return params, opt_state, jnp.mean(losses)


def _batches(rng: np.random.Generator, n: int, batch_size: int):
  """A shuffled epoch as [num_batches, batch_size] indices plus a 0/1 pad mask."""
  num_batches = -(-n // batch_size)
  idx = np.zeros(num_batches * batch_size, np.int32)
  w = np.zeros(num_batches * batch_size, np.float32)
  idx[:n], w[:n] = rng.permutation(n), 1.0
  return idx.reshape(num_batches, batch_size), w.reshape(num_batches, batch_size)


def train_module(module: nn.Module, x, target, loss_kind: str, *, learning_rate: float,
                 batch_size: int, epochs: int, seed: int = 0,
                 params: Params | None = None) -> tuple[Params, list[float]]:
  """Adam on `loss_kind` ('xent' with int targets, 'mse'); returns (params, per-epoch loss).

  Epoch e visits rows in the order np.random.default_rng(seed)'s e-th
  permutation; `params` overrides the seeded init (MLPHead: torch Linear's
  U(+-1/sqrt(fan_in)) kernels, zero biases).
  """
  x = jnp.asarray(x, jnp.float32)
  target = jnp.asarray(target, jnp.int32 if loss_kind == 'xent' else jnp.float32)
  if params is None:
    params = _init(module, jax.random.key(seed), x[:1])
  opt_state = optax.adam(learning_rate).init(params)
  lr = jnp.float32(learning_rate)
  batch_size = min(batch_size, len(x))  # Tiny sets: one batch, no padding waste.
  rng = np.random.default_rng(seed)
  history = []
  for _ in range(epochs):
    idx, w = _batches(rng, len(x), batch_size)
    params, opt_state, loss = _epoch(module, loss_kind, params, opt_state, lr, x, target,
                                     jnp.asarray(idx), jnp.asarray(w))
    history.append(loss)
  return params, [float(l) for l in jax.device_get(history)]


@functools.partial(jax.jit, static_argnames='module')
def _init(module: nn.Module, key, x):
  return module.init(key, x)['params']  # Jitted: eager init compiles op by op (~1 s).


@functools.partial(jax.jit, static_argnames='module')
def _apply(module: nn.Module, params, x):
  return module.apply({'params': params}, x)


def _input_stats(x, standardize: bool):
  if not standardize:
    return {'mean': jnp.zeros(x.shape[1]), 'std': jnp.ones(x.shape[1])}
  x = np.asarray(x, np.float64)
  return {'mean': jnp.asarray(x.mean(0), jnp.float32),
          'std': jnp.asarray(np.maximum(x.std(0), 1e-6), jnp.float32)}


# ---- Linear probe (tool classification) ----

def remap_labels(train_labels, test_labels=None):
  """Dataset tool ids -> 0..C-1 by the sorted classes present in train.

  Returns (train_idx, test_idx or None, classes). Raises if test has a class
  the probe never saw in training.
  """
  classes = np.unique(np.asarray(train_labels))
  train_idx = np.searchsorted(classes, train_labels).astype(np.int32)
  if test_labels is None:
    return train_idx, None, classes
  test_labels = np.asarray(test_labels)
  missing = np.setdiff1d(np.unique(test_labels), classes)
  if missing.size:
    raise ValueError(f'Test labels {missing.tolist()} are absent from train (train classes '
                     f'{classes.tolist()}); a probe cannot predict a class it never saw.')
  return train_idx, np.searchsorted(classes, test_labels).astype(np.int32), classes


def fit_linear_probe(x, labels, num_classes: int, *, learning_rate: float = 3e-4,
                     batch_size: int = 256, epochs: int = 20, seed: int = 0,
                     standardize: bool = False) -> tuple[Params, Predict]:
  """Logistic regression on frozen features; labels already in 0..C-1.

  standardize=False as the authors (raw h); True z-scores inputs with the
  train mean/std, which the fitted params carry. Returns (params, predict)
  with predict(params, x) -> logits [N, C].
  """
  stats = _input_stats(x, standardize)
  module = MLPHead(hidden_dims=(), out_dim=int(num_classes))
  xs = (jnp.asarray(x, jnp.float32) - stats['mean']) / stats['std']
  head, history = train_module(module, xs, labels, 'xent', learning_rate=learning_rate,
                               batch_size=batch_size, epochs=epochs, seed=seed)
  params = {'head': head, 'input': stats, 'loss_history': jnp.asarray(history)}
  return params, functools.partial(_predict_standardised, module)


def _predict_standardised(module, params, x):
  x = (jnp.asarray(x, jnp.float32) - params['input']['mean']) / params['input']['std']
  return _apply(module, params['head'], x)


def accuracy_summary(correct) -> dict[str, float]:
  return {'accuracy': float(np.mean(correct)), 'num_test': int(len(correct))}


def chance_levels(train_idx, test_idx, num_classes: int) -> dict[str, float]:
  """Chance: 1/C over the C classes the probe was trained on, 1/C' over the C' classes
  the test split holds (a split may lack some), and the train majority's test share."""
  majority = np.bincount(train_idx, minlength=num_classes).argmax()
  present = int(len(np.unique(test_idx)))
  return {'num_classes': int(num_classes), 'chance_uniform': 1.0 / num_classes,
          'test_classes': present, 'chance_present': 1.0 / max(present, 1),
          'chance_majority': float(np.mean(test_idx == majority))}


def classify(train_feats, train_labels, test_feats, test_labels, num_classes: int | None = None,
             **probe_kw) -> dict[str, Any]:
  """Fit the probe on train, top-1 accuracy on test.

  Labels are dataset tool ids; they are remapped by the classes present in
  train. `num_classes`, if given, must match that count (a guard against a
  train split missing a tool). Chance: `chance_uniform` = 1/C and
  `chance_majority` = test share of the commonest train class (what always
  predicting it would score).
  """
  train_idx, test_idx, classes = remap_labels(train_labels, test_labels)
  if num_classes is not None and num_classes != len(classes):
    raise ValueError(f'Expected {num_classes} classes, train has {len(classes)}: '
                     f'{classes.tolist()}')
  params, predict = fit_linear_probe(train_feats, train_idx, len(classes), **probe_kw)
  result = accuracy_summary(correct_rows(predict, params, test_feats, test_idx))
  return {**result, **chance_levels(train_idx, test_idx, len(classes)), 'classes': classes.tolist(),
          'num_train': int(len(train_idx)), 'train_loss': float(params['loss_history'][-1])}


def correct_rows(predict, params, feats, labels) -> np.ndarray:
  """Per-row top-1 correctness [N] (bool)."""
  return np.asarray(jnp.argmax(predict(params, feats), -1)) == np.asarray(labels)


class CollapsedProbeWarning(UserWarning):
  """A probe predicted one class for every test row: its accuracy is that class's share."""


def predicted_classes(predict, params, feats) -> int:
  return int(len(np.unique(np.asarray(jnp.argmax(predict(params, feats), -1)))))


# ---- Pose head ----

def fit_pose_head(x, pose, *, hidden_dims: Sequence[int] = (256, 256), learning_rate: float = 1e-3,
                  batch_size: int = 256, epochs: int = 50, seed: int = 0,
                  standardize_inputs: bool = False) -> tuple[Params, Predict]:
  """MLP x -> (y_mm, z_mm, theta_deg), MSE on targets z-scored with the train
  mean/std. lr 1e-3 and 50 epochs are our choice: the paper states neither.
  Returns (params, predict) with predict(params, x) -> pose [N, 3] in mm/deg.
  """
  pose = np.asarray(pose, np.float64)
  target_stats = {'mean': jnp.asarray(pose.mean(0), jnp.float32),
                  'std': jnp.asarray(np.maximum(pose.std(0), 1e-6), jnp.float32)}
  stats = _input_stats(x, standardize_inputs)
  module = MLPHead(hidden_dims=tuple(hidden_dims), out_dim=pose.shape[1])
  xs = (jnp.asarray(x, jnp.float32) - stats['mean']) / stats['std']
  ys = (jnp.asarray(pose, jnp.float32) - target_stats['mean']) / target_stats['std']
  head, history = train_module(module, xs, ys, 'mse', learning_rate=learning_rate,
                               batch_size=batch_size, epochs=epochs, seed=seed)
  params = {'head': head, 'input': stats, 'target': target_stats,
            'loss_history': jnp.asarray(history)}
  return params, functools.partial(_predict_pose, module)


def _predict_pose(module, params, x):
  out = _predict_standardised(module, params, x)
  return out * params['target']['std'] + params['target']['mean']


def fit_pose_per_finger(feats: Mapping, key: str = 'h', **pose_kw) -> dict[int, tuple]:
  """One pose head per finger (0 right, 1 left), as the authors: {finger: (params, predict)}."""
  finger = np.asarray(feats['finger'])
  heads = {}
  for f in np.unique(finger):
    rows = finger == f
    heads[int(f)] = fit_pose_head(np.asarray(feats[key])[rows], np.asarray(feats['pose'])[rows],
                                  **pose_kw)
  return heads


def predict_pose_per_finger(heads: Mapping[int, tuple], feats: Mapping, key: str = 'h') -> np.ndarray:
  """[N, 3] predictions, each row by the head of its own finger."""
  finger = np.asarray(feats['finger'])
  x = np.asarray(feats[key])
  out = np.full((len(x), 3), np.nan, np.float32)
  for f in np.unique(finger):
    if int(f) not in heads:
      raise ValueError(f'No pose head for finger {int(f)} (trained: {sorted(heads)}).')
    params, predict = heads[int(f)]
    out[finger == f] = np.asarray(predict(params, x[finger == f]))
  return out


def pose_error_stats(pred, true) -> dict[str, Any]:
  """Signed error = pred - true per axis: mean and (population) std in mm/deg,
  and the share of |theta error| <= 5 and <= 10 degrees. No angle wrapping:
  theta spans a small range, far from +-180."""
  err = np.asarray(pred, np.float64) - np.asarray(true, np.float64)
  out: dict[str, Any] = {axis: {'mean': float(err[:, i].mean()), 'std': float(err[:, i].std())}
                         for i, axis in enumerate(POSE_AXES)}
  abs_theta = np.abs(err[:, 2])
  out['theta_within_5'] = float(np.mean(abs_theta <= 5.0))
  out['theta_within_10'] = float(np.mean(abs_theta <= 10.0))
  out['num_test'] = int(len(err))
  return out


