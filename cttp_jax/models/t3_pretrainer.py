"""T3's three pretraining objectives: the backbone plus one mode's head, and its loss.

    pretrainer = make_pretrainer(config)      # config: cttp_jax/configs/t3.py
    params = pretrainer.init({'params': k, 'masking': k}, images)['params']
    loss, metrics = pretrain_loss(pretrainer, params, batch, rng, (pose_mean, pose_std))

All three modes train the same T3Model (params['backbone']) with a different
head next to it; evaluation then discards the head and probes the cls feature
like any other encoder. Batches are dicts of arrays: 'bubble', 'gelslim'
[B, S, S, 3], 'tool' int [B], 'pose' float [B, 3] (data_prep/pose.py POSE_FIELDS).
"""

from typing import Any, Mapping, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax

from cttp_jax.models import mae
from cttp_jax.models.heads import MLPHead
from cttp_jax.models.t3 import T3Model, make_t3

MODES = ('mae', 'class', 'pose')
_LABELS = {'mae': (), 'class': ('tool',), 'pose': ('pose',)}


class T3Pretrainer(nn.Module):
  """The backbone plus one mode's head; returns raw outputs, the losses are below.

  mae:   {sensor: {'pred': [B, L, p*p*C], 'mask': [B, L]}}, one MAEDecoder per
         sensor (T3 reconstructs each sensor with its own decoder, since the
         sensors' images differ) unless share_decoder; needs rng 'masking'.
  class: {sensor: logits [B, num_classes]}, one linear head for all sensors.
  pose:  {sensor: [B, 3]} standardised (y, z, theta), one MLPHead for all sensors.
  """
  backbone: T3Model
  mode: str
  mask_ratio: float = 0.4
  decoder_dim: int = 512
  decoder_depth: int = 8
  decoder_heads: int = 16
  share_decoder: bool = False
  num_classes: int = 12
  pose_hidden_dims: Sequence[int] = (256, 256)

  def setup(self):
    if self.mode not in MODES:
      raise ValueError(f'Unknown T3 pretraining mode {self.mode!r}; expected one of {MODES}.')
    sensors = self.backbone.sensors
    if self.mode == 'mae':
      make = lambda name: mae.MAEDecoder(self.decoder_dim, self.decoder_depth,
                                         self.decoder_heads, self.backbone.mlp_ratio,
                                         self.backbone.dtype, name=name)
      if self.share_decoder:
        shared = make('decoder')
        self.decoders = {s: shared for s in sensors}
      else:
        self.decoders = {s: make(f'decoder_{s}') for s in sensors}
    elif self.mode == 'class':
      # Zero kernel, as timm's ViT head: training starts at the uniform
      # prediction (loss log C) whatever the random features are.
      self.class_head = nn.Dense(self.num_classes, kernel_init=nn.initializers.zeros,
                                 name='class_head')
    else:
      self.pose_head = MLPHead(tuple(self.pose_hidden_dims), 3, name='pose_head')

  def __call__(self, images: Mapping[str, Any]):
    sensors = self.backbone.sensors
    images = {s: images[s] for s in sensors}
    if self.mode != 'mae':
      tokens = self.backbone.tokens_all(images, train=True)
      head = self.class_head if self.mode == 'class' else self.pose_head
      return {s: head(tokens[s][:, 0]) for s in sensors}
    p = self.backbone.patch_size
    masking = {}
    for s, x in images.items():
      b, hh, ww, _ = x.shape
      # A fresh mask per sensor and step: make_rng folds in a counter per call.
      noise = jax.random.uniform(self.make_rng('masking'), (b, (hh // p) * (ww // p)))
      masking[s] = mae.random_masking(noise, self.mask_ratio)  # (ids_keep, mask, ids_restore)
    tokens = self.backbone.tokens_all(images, train=True,
                                      ids_keep={s: m[0] for s, m in masking.items()})
    out = {}
    for s, x in images.items():
      _, mask, ids_restore = masking[s]
      grid = (x.shape[1] // p, x.shape[2] // p)
      pred = self.decoders[s](tokens[s], ids_restore, grid, p * p * x.shape[3])
      out[s] = {'pred': pred, 'mask': mask}
    return out


def make_pretrainer(config: ml_collections.ConfigDict) -> T3Pretrainer:
  """T3Pretrainer from a cttp_jax/configs/t3.py config (its model and pretraining)."""
  pt = config.pretraining
  return T3Pretrainer(make_t3(config.model), pt.mode, mask_ratio=pt.mask_ratio,
                      decoder_dim=pt.decoder_dim, decoder_depth=pt.decoder_depth,
                      decoder_heads=pt.decoder_heads, share_decoder=pt.share_decoder,
                      num_classes=pt.num_classes, pose_hidden_dims=tuple(pt.pose_hidden_dims))


def batch_keys(pretrainer: T3Pretrainer) -> tuple[str, ...]:
  """The batch keys a mode reads (images, then its label), so that extra
  (e.g. string) fields never reach jit."""
  if pretrainer.mode not in MODES:
    raise ValueError(f'Unknown T3 pretraining mode {pretrainer.mode!r}; expected one of {MODES}.')
  return tuple(pretrainer.backbone.sensors) + _LABELS[pretrainer.mode]


def pose_statistics(poses) -> tuple[np.ndarray, np.ndarray]:
  """Per-component mean and std (ddof 0) of [N, 3] training poses, for standardisation."""
  poses = np.asarray(poses, np.float64)
  return poses.mean(axis=0), np.maximum(poses.std(axis=0), 1e-8)


def pretrain_loss(pretrainer: T3Pretrainer, params, batch, rng, pose_stats):
  """The mode's loss and metrics, averaged over sensors.

  mae: norm-pix MSE over masked patches; class: softmax cross-entropy on 'tool';
  pose: MSE of the standardised (y, z, theta), (pose - mean) / std with
  pose_stats = (mean, std), unused by the other modes. rng draws the MAE masks.
  """
  mode, sensors = pretrainer.mode, pretrainer.backbone.sensors
  outputs = pretrainer.apply({'params': params}, {s: batch[s] for s in sensors},
                             rngs={'masking': rng})
  metrics, losses = {}, []
  for s in sensors:
    out = outputs[s]
    if mode == 'mae':
      target = mae.patchify(batch[s].astype(jnp.float32), pretrainer.backbone.patch_size)
      loss = mae.norm_pix_loss(out['pred'], target, out['mask'])
    elif mode == 'class':
      logits, labels = out.astype(jnp.float32), batch['tool'].astype(jnp.int32)
      loss = optax.softmax_cross_entropy_with_integer_labels(logits, labels).mean()
      metrics[f'acc_{s}'] = jnp.mean(jnp.argmax(logits, -1) == labels)
    else:
      mean, std = pose_stats
      target = (batch['pose'].astype(jnp.float32) - mean) / std
      loss = jnp.mean((out.astype(jnp.float32) - target) ** 2)
    metrics[f'loss_{s}'] = loss
    losses.append(loss)
  metrics['loss'] = loss = jnp.mean(jnp.stack(losses))
  return loss, metrics
