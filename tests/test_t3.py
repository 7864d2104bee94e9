"""T3 baseline: MAE masking and norm-pix loss against numpy, patch helpers, the
model's structure, and one short training run per pretraining mode. The paper
preset is only traced (eval_shape); anything that runs is the tiny preset."""

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cttp_jax import t3_pretrain
from cttp_jax.models import t3
from cttp_jax.models.t3 import T3Model

# rbg keys: threefry init of even a tiny transformer compiles slowly on CPU.
RNG = jax.random.key(0, impl='rbg')
CFG = t3.t3_tiny_config()
SENSORS = ('bubble', 'gelslim')
B, S = 4, CFG['image_size']


def _batch(seed=0):
  r = np.random.default_rng(seed)
  return {'bubble': r.normal(size=(B, S, S, 3)).astype(np.float32),
          'gelslim': r.normal(size=(B, S, S, 3)).astype(np.float32),
          'tool': r.integers(0, 12, size=(B,)).astype(np.int32),
          'finger': np.zeros((B,), np.int32),
          'pose': r.normal(size=(B, 3)).astype(np.float32) * [2.0, 3.0, 10.0]}


BATCH = _batch()
MODEL = t3.make_t3(CFG)
# init_with_output: __call__'s all-sensor features (trunk run once) come free.
# Unoptimised XLA for init (run once): about half the CPU compile time.
ALL_H, VARIABLES = jax.jit(lambda r, x: MODEL.init_with_output(r, x),
                           compiler_options={'xla_backend_optimization_level': 0})(
    RNG, {s: BATCH[s] for s in SENSORS})
TOKENS = jax.jit(lambda v, x, ids: MODEL.apply(v, x, 'bubble', ids_keep=ids, method=T3Model.tokens))
EMBED = {s: jax.jit(lambda v, x, s=s: MODEL.apply(v, x, s, method=T3Model.embed))
         for s in SENSORS}


# ---- masking and loss vs numpy ----

def np_random_masking(noise, mask_ratio):
  """The MAE paper's recipe, written out in numpy."""
  n, length = noise.shape
  len_keep = int(length * (1 - mask_ratio))
  ids_shuffle = np.argsort(noise, axis=1, kind='stable')
  ids_restore = np.argsort(ids_shuffle, axis=1, kind='stable')
  ids_keep = ids_shuffle[:, :len_keep]
  mask = np.ones((n, length), np.float32)
  mask[:, :len_keep] = 0
  mask = np.take_along_axis(mask, ids_restore, axis=1)
  return ids_keep, mask, ids_restore


@pytest.mark.parametrize('length,ratio,expected_keep', [(16, 0.4, 9), (196, 0.4, 117),
                                                         (10, 0.3, 7), (49, 0.75, 12)])
def test_random_masking_matches_numpy(length, ratio, expected_keep):
  noise = np.random.default_rng(length).uniform(size=(5, length)).astype(np.float32)
  ids_keep, mask, ids_restore = map(np.asarray, t3.random_masking(jnp.asarray(noise), ratio))
  ref_keep, ref_mask, ref_restore = np_random_masking(noise, ratio)
  assert t3.num_kept(length, ratio) == expected_keep
  np.testing.assert_array_equal(ids_keep, ref_keep)
  np.testing.assert_array_equal(mask, ref_mask)
  np.testing.assert_array_equal(ids_restore, ref_restore)
  # Exact count per row; masked = exactly the patches outside the kept set.
  np.testing.assert_array_equal(mask.sum(axis=1), length - expected_keep)
  for row in range(noise.shape[0]):
    kept = set(np.argsort(noise[row])[:expected_keep].tolist())
    assert set(ids_keep[row].tolist()) == kept
    assert {i for i in range(length) if mask[row, i] == 0} == kept
  # Unshuffle: [kept tokens, masked tokens] gathered by ids_restore is patch order.
  x = np.arange(5 * length).reshape(5, length) * 10
  shuffled = np.take_along_axis(x, np.argsort(noise, axis=1, kind='stable'), axis=1)
  np.testing.assert_array_equal(np.take_along_axis(shuffled, ids_restore, axis=1), x)
  np.testing.assert_array_equal(
      np.take_along_axis(x, ids_keep, axis=1), shuffled[:, :expected_keep])


def test_norm_pix_loss_matches_numpy():
  r = np.random.default_rng(1)
  n, length, dim = 3, 6, 12
  pred = r.normal(size=(n, length, dim)).astype(np.float32)
  target = (r.normal(size=(n, length, dim)) * 3 + 2).astype(np.float32)
  mask = np.zeros((n, length), np.float32)
  mask[0, [1, 4]] = mask[1, [0]] = mask[2, [2, 3, 5]] = 1
  total, count = 0.0, 0
  for i in range(n):
    for j in range(length):
      if mask[i, j]:
        t = target[i, j].astype(np.float64)
        t = (t - t.mean()) / np.sqrt(t.var(ddof=1) + 1e-6)  # torch .var() is unbiased
        total += np.mean((pred[i, j] - t) ** 2)
        count += 1
  got = float(t3.norm_pix_loss(jnp.asarray(pred), jnp.asarray(target), jnp.asarray(mask)))
  np.testing.assert_allclose(got, total / count, rtol=1e-5)
  # Unmasked patches do not count: changing their predictions changes nothing.
  pred2 = pred.copy()
  pred2[mask == 0] += 100.0
  got2 = float(t3.norm_pix_loss(jnp.asarray(pred2), jnp.asarray(target), jnp.asarray(mask)))
  np.testing.assert_allclose(got2, got, rtol=1e-6)


def test_patchify_order_and_roundtrip():
  r = np.random.default_rng(2)
  p, hh, ww, c = 4, 8, 12, 3
  images = r.normal(size=(2, hh, ww, c)).astype(np.float32)
  patches = np.asarray(t3.patchify(jnp.asarray(images), p))
  assert patches.shape == (2, (hh // p) * (ww // p), p * p * c)
  for b in range(2):
    for i in range(hh // p):
      for j in range(ww // p):
        ref = [images[b, i * p + y, j * p + x, ch]
               for y in range(p) for x in range(p) for ch in range(c)]
        np.testing.assert_array_equal(patches[b, i * (ww // p) + j], ref)
  back = t3.unpatchify(jnp.asarray(patches), p, grid=(hh // p, ww // p))
  np.testing.assert_array_equal(np.asarray(back), images)
  square = images[:, :, :8]
  np.testing.assert_array_equal(np.asarray(t3.unpatchify(t3.patchify(square, p), p)), square)


def test_patch_order_matches_stem_tokens():
  # The stem's conv tokens are in patchify's order: a linear patch embedding
  # equals patchify(x) @ kernel.reshape(p*p*C, D).
  p, d = CFG['patch_size'], CFG['embed_dim']
  conv = VARIABLES['params']['stem_bubble']['patch_embed']
  x = BATCH['bubble']
  ref = t3.patchify(x, p) @ np.asarray(conv['kernel']).reshape(p * p * 3, d) + conv['bias']
  got = jax.lax.conv_general_dilated(
      x, conv['kernel'], (p, p), 'VALID', dimension_numbers=('NHWC', 'HWIO', 'NHWC'))
  got = got.reshape(B, -1, d) + conv['bias']
  np.testing.assert_allclose(np.asarray(got), np.asarray(ref), atol=1e-4)


def test_posemb_sincos_2d():
  emb = np.asarray(t3.posemb_sincos_2d(3, 4, 16))
  assert emb.shape == (1, 12, 16)
  # Row-major: token k is at (y, x) = divmod(k, 4); channel 0 is sin(y), 8 is sin(x).
  np.testing.assert_allclose(emb[0, 6, 0], np.sin(1.0), atol=1e-6)
  np.testing.assert_allclose(emb[0, 6, 8], np.sin(2.0), atol=1e-6)
  assert len({tuple(row) for row in emb[0].round(5)}) == 12
  with pytest.raises(ValueError):
    t3.posemb_sincos_2d(2, 2, 6)


# ---- model structure ----

def test_paper_preset_param_count():
  cfg = t3.t3_paper_config()
  model = t3.make_t3(cfg)
  x = jnp.zeros((1, 224, 224, 3))
  shapes = jax.eval_shape(lambda: model.init(RNG, {s: x for s in SENSORS}))
  n = sum(math.prod(a.shape) for a in jax.tree.leaves(shapes))
  d, m = 384, 1536
  block = 4 * (d * d + d) + (d * m + m) + (m * d + d) + 4 * d
  patch = 16 * 16 * 3 * d + d
  expected = (2 * 3 + 9) * block + 2 * patch + d + 2 * d  # + cls + final LayerNorm
  assert n == expected == 27_208_704
  out = jax.eval_shape(lambda v: model.apply(v, x, 'gelslim', method=T3Model.encode), shapes)
  assert out.shape == (1, 384)


def test_shapes_and_cls_pooling():
  x = BATCH['bubble']
  h, z = EMBED['bubble'](VARIABLES, x)
  assert h.shape == (B, CFG['embed_dim']) and h is not None
  np.testing.assert_array_equal(np.asarray(h), np.asarray(z))  # z = h for T3
  length = (S // CFG['patch_size']) ** 2
  all_ids = jnp.broadcast_to(jnp.arange(length), (B, length))
  tokens = TOKENS(VARIABLES, x, all_ids)
  assert tokens.shape == (B, 1 + length, CFG['embed_dim'])
  np.testing.assert_allclose(np.asarray(tokens[:, 0]), np.asarray(h), atol=1e-6)
  # Final LayerNorm (scale 1, bias 0 at init): every token is standardised.
  np.testing.assert_allclose(np.asarray(tokens.mean(-1)), 0, atol=1e-5)
  np.testing.assert_allclose(np.asarray(tokens.std(-1)), 1, atol=1e-2)
  kept = jax.eval_shape(TOKENS, VARIABLES, x, all_ids[:, :t3.num_kept(length, 0.4)])
  assert kept.shape == (B, 1 + 9, CFG['embed_dim'])


def test_sensors_have_own_stems_and_share_the_trunk():
  params = VARIABLES['params']
  assert set(params) == {'stem_bubble', 'stem_gelslim', 'trunk'}
  assert set(params['trunk']) == {'cls', 'block1', 'encoder_norm'}
  assert set(params['stem_bubble']) == {'patch_embed', 'block1'}
  assert not np.allclose(params['stem_bubble']['patch_embed']['kernel'],
                         params['stem_gelslim']['patch_embed']['kernel'])
  x = BATCH['bubble']
  hb, _ = EMBED['bubble'](VARIABLES, x)
  hg, _ = EMBED['gelslim'](VARIABLES, x)
  assert not np.allclose(np.asarray(hb), np.asarray(hg))
  # __call__ runs the trunk once over both sensors; same features as one by one.
  np.testing.assert_allclose(np.asarray(ALL_H['h']['bubble']), np.asarray(hb), atol=1e-5)
  np.testing.assert_allclose(np.asarray(ALL_H['h']['gelslim']),
                             np.asarray(EMBED['gelslim'](VARIABLES, BATCH['gelslim'])[0]),
                             atol=1e-5)
  # bubble features depend on the bubble stem and the trunk, not the gelslim
  # stem (perturbations reuse the compiled EMBED: same shapes).
  def perturbed(part):
    p = dict(params)
    p[part] = jax.tree.map(lambda a: a + 0.1, params[part])
    return np.asarray(EMBED['bubble']({'params': p}, x)[0])
  np.testing.assert_array_equal(perturbed('stem_gelslim'), np.asarray(hb))
  assert not np.allclose(perturbed('stem_bubble'), np.asarray(hb))
  assert not np.allclose(perturbed('trunk'), np.asarray(hb))
  with pytest.raises(ValueError, match='Unknown sensor'):
    MODEL.apply(VARIABLES, x, 'digit', method=T3Model.encode)


def test_learned_posemb_and_shared_decoder_variants():
  images = {s: jnp.zeros((2, S, S, 3)) for s in SENSORS}
  rngs = {'params': RNG, 'masking': RNG}
  learn = t3.make_t3({**CFG, 'posemb': 'learn'})
  params = jax.eval_shape(lambda: learn.init(RNG, images))['params']
  assert params['stem_gelslim']['pos_embedding'].shape == (1, 16, CFG['embed_dim'])
  shared = t3_pretrain.make_pretrainer({**CFG, 'share_decoder': True}, 'mae')
  params = jax.eval_shape(lambda: shared.init(rngs, images))['params']
  assert set(params) == {'backbone', 'decoder'}
  out = jax.eval_shape(lambda: shared.init_with_output(rngs, images)[0])
  assert out['bubble']['pred'].shape == (2, 16, 8 * 8 * 3)
  assert out['bubble']['mask'].shape == (2, 16)
  with pytest.raises(ValueError, match='Unknown posemb'):
    jax.eval_shape(lambda: t3.make_t3({**CFG, 'posemb': 'rope'}).init(RNG, images))


# ---- pretraining ----

def test_config_and_argument_errors():
  with pytest.raises(ValueError, match='Unknown T3 config keys'):
    t3_pretrain.make_pretrainer({**CFG, 'decoder_width': 3}, 'mae')
  with pytest.raises(ValueError, match='pose_mean'):
    t3_pretrain.make_loss_fn(t3_pretrain.make_pretrainer(CFG, 'pose'))
  with pytest.raises(ValueError, match='Unknown T3 pretraining mode'):
    t3_pretrain.make_pretrainer(CFG, 'simclr').init(RNG, {s: BATCH[s] for s in SENSORS})


@pytest.mark.parametrize('mode', t3_pretrain.MODES)
def test_pretraining_lowers_the_loss(mode):
  pose_mean, pose_std = t3_pretrain.pose_statistics(BATCH['pose'])
  pretrainer = t3_pretrain.make_pretrainer(CFG, mode, 12, (32,))
  batch = t3_pretrain.select_batch(pretrainer, BATCH)
  assert 'finger' not in batch
  params0 = t3_pretrain.init_params(pretrainer, batch, RNG)
  if mode == 'mae':
    assert set(params0) == {'backbone', 'decoder_bubble', 'decoder_gelslim'}
    # MAE masks differ per step: compare before/after under one fixed mask.
    loss_fn = jax.jit(t3_pretrain.make_loss_fn(pretrainer))
    eval_rng = jax.random.key(7, impl='rbg')
    loss0, metrics0 = loss_fn(params0, batch, eval_rng)
    assert float(metrics0['loss_bubble']) > 0 and float(metrics0['loss_gelslim']) > 0
  seen = []
  params = t3_pretrain.pretrain_t3(
      CFG, mode, itertools.repeat(BATCH), num_steps=8, lr=3e-3, seed=RNG, params=params0,
      schedule='constant', num_classes=12, pose_mean=pose_mean, pose_std=pose_std,
      pose_hidden_dims=(32,), on_step=lambda i, m: seen.append((i, float(m['loss']))))
  assert [i for i, _ in seen] == list(range(8))
  if mode == 'mae':
    loss1, _ = loss_fn(params, batch, eval_rng)
  else:
    # No randomness: the loss logged at step i is the loss of the step-i params.
    loss0, loss1 = seen[0][1], seen[-1][1]
    if mode == 'class':
      np.testing.assert_allclose(loss0, np.log(12), rtol=1e-5)  # zero-init head
  assert float(loss1) < 0.9 * float(loss0), (mode, float(loss0), float(loss1))
  # The backbone drops straight into T3Model for evaluation.
  h, _ = EMBED['gelslim']({'params': params['backbone']}, BATCH['gelslim'])
  assert h.shape == (B, CFG['embed_dim']) and np.all(np.isfinite(np.asarray(h)))
  if mode == 'class':
    # Same settings and shapes: the compiled step is reused, nothing recompiles.
    with pytest.raises(ValueError, match='ran out after 2 of 8'):
      t3_pretrain.pretrain_t3(CFG, mode, [BATCH, BATCH], num_steps=8, lr=3e-3, seed=RNG,
                              params=params0, schedule='constant', pose_hidden_dims=(32,))
