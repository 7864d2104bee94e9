"""T3 baseline: MAE masking and norm-pix loss against numpy, patch helpers, the
model's structure, the configs, the optimiser against a numpy AdamW, and a
non-finite batch (a short training of each pretraining mode on a fixed batch:
test_t3_slow.py). The paper size is only traced (eval_shape); anything that runs
is the tiny size."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cttp_jax.configs import loader
from cttp_jax.configs import t3 as t3_configs
from cttp_jax.models import mae
from cttp_jax.models import t3
from cttp_jax.models import t3_pretrainer
from cttp_jax.models.t3 import T3Model
from cttp_jax.training import state as state_lib
from cttp_jax.training import t3 as t3_training

# rbg keys: threefry init of even a tiny transformer compiles slowly on CPU.
RNG = jax.random.key(0, impl='rbg')
CONFIG = t3_configs.get_config('size=tiny')
CFG = CONFIG.model
SENSORS = ('bubble', 'gelslim')
B, S = 4, CONFIG.data.image_size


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


def _config(arg='size=tiny', **pretraining):
  config = t3_configs.get_config(arg)
  config.pretraining.update(pretraining)
  return config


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
  ids_keep, mask, ids_restore = map(np.asarray, mae.random_masking(jnp.asarray(noise), ratio))
  ref_keep, ref_mask, ref_restore = np_random_masking(noise, ratio)
  assert mae.num_kept(length, ratio) == expected_keep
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
  got = float(mae.norm_pix_loss(jnp.asarray(pred), jnp.asarray(target), jnp.asarray(mask)))
  np.testing.assert_allclose(got, total / count, rtol=1e-5)
  # Unmasked patches do not count: changing their predictions changes nothing.
  pred2 = pred.copy()
  pred2[mask == 0] += 100.0
  got2 = float(mae.norm_pix_loss(jnp.asarray(pred2), jnp.asarray(target), jnp.asarray(mask)))
  np.testing.assert_allclose(got2, got, rtol=1e-6)


def test_patchify_order_and_roundtrip():
  r = np.random.default_rng(2)
  p, hh, ww, c = 4, 8, 12, 3
  images = r.normal(size=(2, hh, ww, c)).astype(np.float32)
  patches = np.asarray(mae.patchify(jnp.asarray(images), p))
  assert patches.shape == (2, (hh // p) * (ww // p), p * p * c)
  for b in range(2):
    for i in range(hh // p):
      for j in range(ww // p):
        ref = [images[b, i * p + y, j * p + x, ch]
               for y in range(p) for x in range(p) for ch in range(c)]
        np.testing.assert_array_equal(patches[b, i * (ww // p) + j], ref)
  back = mae.unpatchify(jnp.asarray(patches), p, grid=(hh // p, ww // p))
  np.testing.assert_array_equal(np.asarray(back), images)
  square = images[:, :, :8]
  np.testing.assert_array_equal(np.asarray(mae.unpatchify(mae.patchify(square, p), p)), square)


def test_patch_order_matches_stem_tokens():
  # The stem's conv tokens are in patchify's order: a linear patch embedding
  # equals patchify(x) @ kernel.reshape(p*p*C, D).
  p, d = CFG.patch_size, CFG.embed_dim
  conv = VARIABLES['params']['stem_bubble']['patch_embed']
  x = BATCH['bubble']
  ref = mae.patchify(x, p) @ np.asarray(conv['kernel']).reshape(p * p * 3, d) + conv['bias']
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
  model = t3.make_t3(t3_configs.get_config('size=paper').model)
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
  assert h.shape == (B, CFG.embed_dim) and h is not None
  np.testing.assert_array_equal(np.asarray(h), np.asarray(z))  # z = h for T3
  length = (S // CFG.patch_size) ** 2
  all_ids = jnp.broadcast_to(jnp.arange(length), (B, length))
  tokens = TOKENS(VARIABLES, x, all_ids)
  assert tokens.shape == (B, 1 + length, CFG.embed_dim)
  np.testing.assert_allclose(np.asarray(tokens[:, 0]), np.asarray(h), atol=1e-6)
  # Final LayerNorm (scale 1, bias 0 at init): every token is standardised.
  np.testing.assert_allclose(np.asarray(tokens.mean(-1)), 0, atol=1e-5)
  np.testing.assert_allclose(np.asarray(tokens.std(-1)), 1, atol=1e-2)
  kept = jax.eval_shape(TOKENS, VARIABLES, x, all_ids[:, :mae.num_kept(length, 0.4)])
  assert kept.shape == (B, 1 + 9, CFG.embed_dim)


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
  learn = t3.make_t3(dict(CFG, posemb='learn'))
  params = jax.eval_shape(lambda: learn.init(RNG, images))['params']
  assert params['stem_gelslim']['pos_embedding'].shape == (1, 16, CFG.embed_dim)
  shared = t3_pretrainer.make_pretrainer(_config(share_decoder=True))
  params = jax.eval_shape(lambda: shared.init(rngs, images))['params']
  assert set(params) == {'backbone', 'decoder'}
  out = jax.eval_shape(lambda: shared.init_with_output(rngs, images)[0])
  assert out['bubble']['pred'].shape == (2, 16, 8 * 8 * 3)
  assert out['bubble']['mask'].shape == (2, 16)
  with pytest.raises(ValueError, match='Unknown posemb'):
    jax.eval_shape(lambda: t3.make_t3(dict(CFG, posemb='rope')).init(RNG, images))


# ---- configs and optimiser ----

def test_config_sizes_and_argument_errors():
  demo, tiny, paper = (t3_configs.get_config(f'size={s}') for s in ('demo', 'tiny', 'paper'))
  assert (paper.model.embed_dim, paper.model.encoder_depth, paper.model.trunk_depth) == (384, 3, 9)
  assert (paper.data.image_size, paper.pretraining.decoder_dim) == (224, 512)
  assert demo.data.image_size == loader.load_config(loader.config_path('demo')).data.image_size
  assert (tiny.data.image_size, tiny.train.num_steps, tiny.train.global_batch_size) == (32, 10, 16)
  assert t3_configs.get_config('size=tiny,image_size=16').data.image_size == 16
  # The optimiser fields are CTTP's, plus the two MAE ones make_optimizer reads.
  cttp_optim = set(loader.load_config(loader.config_path('demo')).optim)
  assert cttp_optim | {'b2', 'decay_kernels_only'} == set(tiny.optim)
  for arg, message in [('size=huge', "size='huge'"), ('mode=simclr', "mode='simclr'"),
                       ('depth=3', "'depth' is not known")]:
    with pytest.raises(loader.ConfigError, match=message):
      t3_configs.get_config(arg)
  bad = t3_pretrainer.T3Pretrainer(MODEL, 'simclr')
  with pytest.raises(ValueError, match='Unknown T3 pretraining mode'):
    bad.init(RNG, {s: BATCH[s] for s in SENSORS})


def test_optimizer_is_maes_adamw():
  """Two steps of state_lib.make_optimizer on T3's optim section vs AdamW written out in
  numpy: betas (0.9, 0.95), eps 1e-8, lr 1.5e-4 on a cosine decay, decoupled decay
  0.05 on kernels only."""
  config = _config()
  steps = 4
  tx = state_lib.make_optimizer(config, total_steps=steps)
  params = {'dense': {'kernel': jnp.full((2, 2), 2.0), 'bias': jnp.full((2,), 3.0)}}
  grads = [{'dense': {'kernel': jnp.full((2, 2), 0.5 * (k + 1)), 'bias': jnp.full((2,), -1.0)}}
           for k in range(2)]
  opt_state = tx.init(params)
  got = params
  for g in grads:
    updates, opt_state = tx.update(g, opt_state, got)
    got = jax.tree.map(lambda p, u: p + u, got, updates)
  for name, decays in (('kernel', True), ('bias', False)):
    p = np.asarray(params['dense'][name], np.float64)
    m = v = 0.0
    for t, g in enumerate(grads, start=1):
      g = np.asarray(g['dense'][name], np.float64)
      lr = 0.5 * 1.5e-4 * (1 + np.cos(np.pi * (t - 1) / steps))
      m, v = 0.9 * m + 0.1 * g, 0.95 * v + 0.05 * g ** 2
      step = (m / (1 - 0.9 ** t)) / (np.sqrt(v / (1 - 0.95 ** t)) + 1e-8)
      p = p - lr * (step + (0.05 * p if decays else 0.0))
    np.testing.assert_allclose(np.asarray(got['dense'][name]), p, rtol=1e-6, err_msg=name)


# ---- pretraining ----


def test_nonfinite_batch_leaves_the_state_unchanged():
  config = _config(mode='class')
  pretrainer = t3_pretrainer.make_pretrainer(config)
  tx = state_lib.make_optimizer(config, 10)
  state = t3_training.state_initializer(pretrainer, tx, config, (np.zeros(3), np.ones(3)))()
  batch = {k: BATCH[k].copy() for k in t3_pretrainer.batch_keys(pretrainer)}
  batch['bubble'][0, 0, 0, 0] = np.nan
  new_state, metrics = jax.jit(lambda s, b: t3_training.train_step(
      s, b, RNG, pretrainer=pretrainer, tx=tx))(state, batch)
  assert bool(metrics['nonfinite'])
  for x, y in zip(jax.tree.leaves(state), jax.tree.leaves(new_state)):
    np.testing.assert_array_equal(x, y)
