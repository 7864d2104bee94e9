"""T3 baseline pretraining: MAE ('mae'), tool classification ('class'), pose ('pose').

    params = pretrain_t3(t3_tiny_config(), 'mae', batches, num_steps=100)
    backbone = make_t3(t3_tiny_config())
    h, z = backbone.apply({'params': params['backbone']}, x, 'bubble',
                          method=T3Model.embed)

All three modes train the same T3Model (params['backbone']) with a different
head next to it; evaluation then discards the head and probes the cls feature
like any other encoder. Batches are dicts of arrays: 'bubble', 'gelslim'
[B, S, S, 3], 'tool' int [B], 'pose' float [B, 3] (y_mm, z_mm, theta_deg);
other keys are ignored.
"""

import functools
import itertools
from typing import Any, Callable, Iterable, Mapping, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from cttp_jax.models.heads import MLPHead
from cttp_jax.models.t3 import (MODEL_KEYS, MAEDecoder, T3Model, make_t3, norm_pix_loss, patchify,
                               random_masking)

MODES = ('mae', 'class', 'pose')
# Preset keys that configure pretraining rather than the backbone.
PRETRAIN_KEYS = ('image_size', 'mask_ratio', 'decoder_dim', 'decoder_depth', 'decoder_heads',
                 'share_decoder')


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
      make = lambda name: MAEDecoder(self.decoder_dim, self.decoder_depth, self.decoder_heads,
                                     self.backbone.mlp_ratio, self.backbone.dtype, name=name)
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
      masking[s] = random_masking(noise, self.mask_ratio)  # (ids_keep, mask, ids_restore)
    tokens = self.backbone.tokens_all(images, train=True,
                                      ids_keep={s: m[0] for s, m in masking.items()})
    out = {}
    for s, x in images.items():
      _, mask, ids_restore = masking[s]
      grid = (x.shape[1] // p, x.shape[2] // p)
      pred = self.decoders[s](tokens[s], ids_restore, grid, p * p * x.shape[3])
      out[s] = {'pred': pred, 'mask': mask}
    return out


def make_pretrainer(cfg: Mapping[str, Any], mode: str, num_classes: int = 12,
                    pose_hidden_dims: Sequence[int] = (256, 256)) -> T3Pretrainer:
  """T3Pretrainer from a preset dict (t3_paper_config / t3_tiny_config keys)."""
  unknown = set(cfg) - set(MODEL_KEYS) - set(PRETRAIN_KEYS)
  if unknown:
    raise ValueError(f'Unknown T3 config keys {sorted(unknown)}.')
  kwargs = {k: cfg[k] for k in PRETRAIN_KEYS if k in cfg and k != 'image_size'}
  return T3Pretrainer(make_t3(cfg), mode, num_classes=num_classes,
                      pose_hidden_dims=tuple(pose_hidden_dims), **kwargs)


# ---- losses ----

def _labels_needed(mode: str) -> tuple[str, ...]:
  return {'mae': (), 'class': ('tool',), 'pose': ('pose',)}[mode]


def select_batch(pretrainer: T3Pretrainer, batch: Mapping[str, Any]) -> dict[str, Any]:
  """The keys a mode reads, so that extra (e.g. string) fields never reach jit."""
  keys = pretrainer.backbone.sensors + _labels_needed(pretrainer.mode)
  missing = [k for k in keys if k not in batch]
  if missing:
    raise ValueError(f'T3 {pretrainer.mode!r} pretraining needs batch keys {missing}.')
  return {k: batch[k] for k in keys}


def pose_statistics(poses) -> tuple[np.ndarray, np.ndarray]:
  """Per-component mean and std of [N, 3] training poses, for standardisation."""
  poses = np.asarray(poses, np.float64)
  return poses.mean(axis=0), np.maximum(poses.std(axis=0), 1e-8)


def _check_pose_stats(pretrainer: T3Pretrainer, pose_mean, pose_std):
  if pretrainer.mode != 'pose':
    return None
  if pose_mean is None or pose_std is None:
    raise ValueError("mode='pose' needs pose_mean and pose_std (see pose_statistics).")
  return jnp.asarray(pose_mean, jnp.float32), jnp.asarray(pose_std, jnp.float32)


def pretrain_loss(pretrainer: T3Pretrainer, params, batch, rng, pose_stats=None):
  """The mode's loss and metrics, averaged over sensors.

  mae: norm-pix MSE over masked patches; class: softmax cross-entropy on 'tool';
  pose: MSE of the standardised (y, z, theta), (pose - mean) / std with
  pose_stats = (mean, std). rng draws the MAE masks (unused otherwise).
  """
  mode, sensors = pretrainer.mode, pretrainer.backbone.sensors
  outputs = pretrainer.apply({'params': params}, {s: batch[s] for s in sensors},
                             rngs={'masking': rng})
  metrics, losses = {}, []
  for s in sensors:
    out = outputs[s]
    if mode == 'mae':
      target = patchify(batch[s].astype(jnp.float32), pretrainer.backbone.patch_size)
      loss = norm_pix_loss(out['pred'], target, out['mask'])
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


def make_loss_fn(pretrainer: T3Pretrainer, pose_mean=None, pose_std=None) -> Callable:
  """`pretrain_loss` as the pure `(params, batch, rng) -> (loss, metrics)`."""
  pose_stats = _check_pose_stats(pretrainer, pose_mean, pose_std)
  return lambda params, batch, rng: pretrain_loss(pretrainer, params, batch, rng, pose_stats)


# ---- optimisation ----
# init and the train step are module-level jits with the (hashable) pretrainer
# and optimiser settings static: calls with equal settings and shapes reuse
# one compiled program instead of recompiling a fresh closure each time.

class OptConfig(NamedTuple):
  lr: float = 1.5e-4
  num_steps: int = 1
  weight_decay: float = 0.05
  warmup_steps: int = 0
  schedule: str = 'cosine'


# Init runs once, so its program is compiled without backend optimisation:
# on CPU that halves the compile, and the run time does not matter.
@functools.partial(jax.jit, static_argnums=0,
                   compiler_options={'xla_backend_optimization_level': 0})
def _init(pretrainer: T3Pretrainer, rng, images):
  return pretrainer.init({'params': rng, 'masking': rng}, images)['params']


def init_params(pretrainer: T3Pretrainer, batch: Mapping[str, Any], rng):
  """Params for the backbone and the mode's head, shaped by `batch`'s images."""
  return _init(pretrainer, rng, {s: jnp.asarray(batch[s]) for s in pretrainer.backbone.sensors})


def make_optimizer(opt: OptConfig) -> optax.GradientTransformation:
  """MAE's AdamW: betas (0.9, 0.95), decoupled weight decay on kernels only."""
  if opt.schedule == 'cosine':
    lr = optax.warmup_cosine_decay_schedule(0.0, opt.lr, opt.warmup_steps,
                                            max(opt.num_steps, opt.warmup_steps + 1))
  elif opt.schedule == 'constant':
    lr = optax.join_schedules([optax.linear_schedule(0.0, opt.lr, opt.warmup_steps),
                               optax.constant_schedule(opt.lr)], [opt.warmup_steps])
  else:
    raise ValueError(f"Unknown schedule {opt.schedule!r}; expected 'cosine' or 'constant'.")
  # Decay kernels only: not biases (attention's are 2-D [heads, head_dim]),
  # LayerNorm scales, the cls/mask tokens or a learned position embedding.
  decay_mask = lambda params: jax.tree_util.tree_map_with_path(
      lambda path, _: getattr(path[-1], 'key', None) == 'kernel', params)
  return optax.adamw(lr, b1=0.9, b2=0.95, weight_decay=opt.weight_decay, mask=decay_mask)


@functools.partial(jax.jit, static_argnums=(0, 1))
def train_step(pretrainer: T3Pretrainer, opt: OptConfig, params, opt_state, batch, rng,
               pose_stats=None):
  """One AdamW step: -> (params, opt_state, metrics)."""
  grad_fn = jax.value_and_grad(pretrain_loss, argnums=1, has_aux=True)
  (_, metrics), grads = grad_fn(pretrainer, params, batch, rng, pose_stats)
  updates, opt_state = make_optimizer(opt).update(grads, opt_state, params)
  return optax.apply_updates(params, updates), opt_state, metrics


def pretrain_t3(model_cfg: Mapping[str, Any], mode: str, batches: Iterable[Mapping[str, Any]],
                num_steps: int, lr: float = 1.5e-4, seed: int | jax.Array = 0, *,
                weight_decay: float = 0.05, warmup_steps: int = 0, schedule: str = 'cosine',
                num_classes: int = 12, pose_mean=None, pose_std=None,
                pose_hidden_dims: Sequence[int] = (256, 256), params=None,
                on_step: Callable[[int, dict], None] | None = None):
  """Pretrains T3 in `mode` for `num_steps` batches; returns the full params.

  params['backbone'] are the T3Model params for evaluation; the other entry is
  the mode's head. lr 1.5e-4 and weight decay 0.05 are MAE's (and T3's) base
  values, with AdamW betas (0.9, 0.95) and a cosine decay after `warmup_steps`;
  MAE scales lr by batch/256, which the caller may do. `seed` is an int or a
  PRNG key (tests pass rbg keys for fast CPU compiles). `params` resumes from
  given params. `on_step(step, metrics)` gets device arrays, unfetched.
  """
  pretrainer = make_pretrainer(model_cfg, mode, num_classes, pose_hidden_dims)
  pose_stats = _check_pose_stats(pretrainer, pose_mean, pose_std)
  key = jax.random.key(seed) if isinstance(seed, (int, np.integer)) else seed
  init_key, step_key = jax.random.split(key)
  it = iter(batches)
  first = next(it, None)
  if first is None:
    raise ValueError('pretrain_t3 got no batches.')
  if params is None:
    params = init_params(pretrainer, first, init_key)
  opt = OptConfig(float(lr), int(num_steps), float(weight_decay), int(warmup_steps), schedule)
  opt_state = make_optimizer(opt).init(params)
  done = 0
  for batch in itertools.islice(itertools.chain([first], it), num_steps):
    params, opt_state, metrics = train_step(
        pretrainer, opt, params, opt_state, select_batch(pretrainer, batch),
        jax.random.fold_in(step_key, done), pose_stats)
    if on_step is not None:
      on_step(done, metrics)
    done += 1
  if done < num_steps:
    raise ValueError(f'The batch iterator ran out after {done} of {num_steps} steps.')
  return params
