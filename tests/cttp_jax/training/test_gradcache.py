"""GradCache (cttp_jax/training/gradcache.py) against plain steps written out here: the whole
batch as one chunk is the plain step; smaller chunks are a plain step whose
BatchNorm runs chunk by chunk; sharded over 8 devices it is the 1-device result (that, and
the scanned and sigmoid chunks: test_gradcache_slow.py)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cttp_jax import losses
from cttp_jax.configs import tiny
from cttp_jax.models import cttp as cttp_lib
from cttp_jax.rundir import checkpointing
from cttp_jax.rundir import config_io
from cttp_jax.training import config_checks
from cttp_jax.training import gradcache
from cttp_jax.training import state as state_lib
from cttp_jax.training import step as step_lib

M = 16

# The plain loss: every NT-Xent variant off (losses.HARD_NEGATIVE_DEFAULTS).
PLAIN_NT_XENT = tuple(sorted(losses.HARD_NEGATIVE_DEFAULTS.items()))


def _setup(loss_name="nt_xent", learnable_temperature=False):
  config = tiny.get_config()
  config.loss.name = loss_name
  config.model.learnable_temperature = learnable_temperature
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, total_steps=10)
  state = state_lib.init_state(model, tx, config)
  rng = np.random.default_rng(0)
  size = config.data.image_size
  batch = {s: jnp.asarray(rng.normal(size=(M, size, size, 3)), jnp.float32) for s in model.sensors}
  return config, model, tx, state, batch


def _gradcache(model, state, batch, loss_name, chunk_size, num_negatives=0, rng=None,
               chunk_loop="auto"):
  fn = jax.jit(lambda st, b, key: step_lib.loss_and_grads(
      st, b, key, model=model, loss_name=loss_name, num_negatives=num_negatives,
      chunk_size=chunk_size, chunk_loop=chunk_loop))
  (loss, _, _, stats), grads = fn(state, batch, rng if rng is not None else jax.random.key(0))
  return loss, grads, stats


def _per_chunk_reference(model, state, batch, loss_name, chunk_size, num_negatives=0, rng=None):
  """One jax.grad through the encoder run on rows i::n (chunk i of n), in turn."""
  num_chunks = M // chunk_size

  def loss(params):
    stats, z = state.batch_stats, jnp.zeros((M, len(model.sensors), model.head_out_dim))
    for i in range(num_chunks):
      rows = np.arange(i, M, num_chunks)
      out, stats = cttp_lib.apply_model(model, params, stats,
                                        {s: batch[s][rows] for s in model.sensors}, train=True)
      z = z.at[rows].set(cttp_lib.stack_embeddings(out["z"], model.sensors))
    bias = params.get("logit_bias", 0.0)
    return losses.contrastive_loss(loss_name, z, out["temperature"], bias=bias,
                                   num_negatives=num_negatives, rng=rng), stats

  (value, stats), grads = jax.jit(jax.value_and_grad(loss, has_aux=True))(state.params)
  return value, grads, stats


def _assert_trees_close(got, want, rtol=1e-5):
  flat_got, flat_want = jax.tree.leaves(got), jax.tree.leaves(want)
  assert len(flat_got) == len(flat_want)
  scale = max(float(np.max(np.abs(x))) for x in flat_want)
  for a, b in zip(flat_got, flat_want):
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * scale)


def _max_diff(a, b):
  return max(float(np.max(np.abs(x - y))) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_one_chunk_of_the_whole_batch_is_the_plain_step():
  _, model, _, state, batch = _setup()
  want = _gradcache(model, state, batch, "nt_xent", chunk_size=0)
  got = _gradcache(model, state, batch, "nt_xent", chunk_size=M)
  np.testing.assert_allclose(got[0], want[0], rtol=1e-5)
  _assert_trees_close(got[1], want[1])
  _assert_trees_close(got[2], want[2])


def check_chunks_against_the_per_chunk_reference(loss_name, chunk_size, num_negatives, loop):
  """The sigmoid case learns its temperature and bias, whose gradient is the loss's own."""
  _, model, _, state, batch = _setup(loss_name, learnable_temperature=loss_name == "sigmoid")
  rng = jax.random.key(3)
  want = _per_chunk_reference(model, state, batch, loss_name, chunk_size, num_negatives, rng)
  got = _gradcache(model, state, batch, loss_name, chunk_size, num_negatives, rng, loop)
  np.testing.assert_allclose(got[0], want[0], rtol=1e-5)
  _assert_trees_close(got[1], want[1])
  _assert_trees_close(got[2], want[2])  # Running statistics: chunk after chunk.
  assert set(want[1]) >= ({"log_temperature", "logit_bias"} if loss_name == "sigmoid" else set())
  # BatchNorm per chunk is a different gradient from BatchNorm over the whole batch.
  whole = _gradcache(model, state, batch, loss_name, 0, num_negatives, rng)
  assert _max_diff(whole[1], want[1]) > 1e-3 * max(float(np.max(np.abs(x)))
                                                   for x in jax.tree.leaves(want[1]))


# The scanned chunks and the sigmoid loss: test_gradcache_slow.py.
@pytest.mark.parametrize("loss_name,chunk_size,num_negatives,loop", [("nt_xent", 4, 0, "unroll")])
def test_chunks_are_a_plain_step_with_batchnorm_per_chunk(loss_name, chunk_size, num_negatives,
                                                          loop):
  check_chunks_against_the_per_chunk_reference(loss_name, chunk_size, num_negatives, loop)


def test_negative_blocks_in_the_step_are_each_halfs_own_loss():
  """negative_block 8 at batch 16: BatchNorm over all 16 (one encoder pass), the loss the
  mean of each half's own NT-Xent; gradient and statistics are that loss's."""
  _, model, _, state, batch = _setup()

  def halves(params):
    out, stats = cttp_lib.apply_model(model, params, state.batch_stats, batch, train=True)
    z = cttp_lib.stack_embeddings(out["z"], model.sensors)
    return 0.5 * sum(losses.contrastive_loss("nt_xent", z[s:s + 8], out["temperature"])
                     for s in (0, 8)), stats

  (want, want_stats), want_grads = jax.jit(jax.value_and_grad(halves, has_aux=True))(state.params)
  fn = jax.jit(lambda st, b: step_lib.loss_and_grads(st, b, jax.random.key(0), model=model,
                                                  loss_name="nt_xent", negative_block=8))
  (loss, _, _, stats), grads = fn(state, batch)
  np.testing.assert_allclose(loss, want, rtol=1e-5)
  _assert_trees_close(grads, want_grads)
  _assert_trees_close(stats, want_stats)
  whole = _gradcache(model, state, batch, "nt_xent", chunk_size=0)
  assert abs(float(whole[0]) - float(want)) > 1e-4  # Not the whole batch's loss.


def test_scanned_chunks_plan_memory_for_one_chunk():
  """XLA's buffer plan of the gradient: with the chunks scanned it holds about one
  chunk's activations, so 4 chunks need well under the plain step's temporaries."""
  _, model, _, state, batch = _setup()

  def temporaries(chunk_size, loop):
    fn = jax.jit(lambda st, b: step_lib.loss_and_grads(st, b, jax.random.key(0), model=model,
                                                    loss_name="nt_xent", chunk_size=chunk_size,
                                                    chunk_loop=loop)[1])
    return fn.lower(state, batch).compile().memory_analysis().temp_size_in_bytes

  plain, scanned = temporaries(0, "auto"), temporaries(M // 4, "scan")
  assert scanned < 0.6 * plain, (scanned, plain)
  with pytest.raises(ValueError, match="chunk_loop must be one of"):
    gradcache.resolve_loop("while")


def test_nonfinite_chunk_leaves_the_state_unchanged():
  _, model, tx, state, batch = _setup()
  batch = dict(batch, gelslim=batch["gelslim"].at[5, 0, 0, 0].set(jnp.nan))
  step = jax.jit(lambda st, b: step_lib.train_step(st, b, jax.random.key(0), model=model, tx=tx,
                                                loss_name="nt_xent", chunk_size=8))
  new_state, metrics = step(state, batch)
  assert bool(metrics["nonfinite"])
  for a, b in zip(jax.tree.leaves(new_state), jax.tree.leaves(state)):
    np.testing.assert_array_equal(a, b)


def test_chunk_layout_and_config_checks(tiny_dataset_dir):
  x = np.arange(12)
  chunks = np.asarray(gradcache.split_chunks(jnp.asarray(x), 3))
  np.testing.assert_array_equal(chunks, [[0, 3, 6, 9], [1, 4, 7, 10], [2, 5, 8, 11]])
  np.testing.assert_array_equal(gradcache.join_chunks(chunks), x)
  with pytest.raises(ValueError, match="chunk_size 5 does not divide the global batch size 16"):
    gradcache.check_chunk_size(5, 16)
  with pytest.raises(ValueError, match="chunk_size 4 is not divisible by the 8 devices"):
    gradcache.check_chunk_size(4, 16, 8)
  config = tiny.get_config()
  config.data.dir = tiny_dataset_dir
  config.train.chunk_size = 6
  with pytest.raises(ValueError, match="config.train.chunk_size 6 does not divide"):
    config_checks.check_config(config)
  config.train.chunk_size = 8
  config.loss.num_negatives = 31
  with pytest.raises(ValueError, match="num_negatives is 31, but nt_xent at batch 16 has only 30"):
    config_checks.check_config(config)
  config.loss.num_negatives = 30
  config_checks.check_config(config)
  assert config_checks.step_options(config) == {"num_negatives": 30, "chunk_size": 8,
                                        "chunk_loop": "auto", "pairs": "",
                                        "negative_block": 0,
      "hard_negatives": PLAIN_NT_XENT}
  assert config_checks.step_options(tiny.get_config()) == {"num_negatives": 0, "chunk_size": 0,
                                                   "chunk_loop": "auto", "pairs": "",
                                                   "negative_block": 0,
      "hard_negatives": PLAIN_NT_XENT}
  config.loss.num_negatives, config.loss.negative_block = 0, 6
  with pytest.raises(ValueError, match="negative_block is 6, but .* divide the batch of 16"):
    config_checks.check_config(config)
  config.loss.negative_block = 8
  config.data.sampler = dict(config.data.sampler, name="pose_grouped", batch_block=6)
  with pytest.raises(ValueError, match="batch_block is 6, which does not divide .* 16"):
    config_checks.check_config(config)
  config.data.sampler.batch_block = 8
  config_checks.check_config(config)
  assert config_checks.step_options(config)["negative_block"] == 8
  config.train.chunk_loop = "while"
  with pytest.raises(ValueError, match="config.train.chunk_loop must be one of"):
    config_checks.check_config(config)


def test_runs_saved_before_the_new_fields_still_resume():
  saved = config_io.config_to_dict(tiny.get_config())
  for section, field in (("loss", "num_negatives"), ("loss", "init_bias"), ("train", "chunk_size"),
                         ("train", "chunk_loop"), ("data", "cache_dtype")):
    del saved[section][field]
  checkpointing.check_same_config("/run", saved, tiny.get_config())  # Their defaults: the same.
  chunked = tiny.get_config()
  chunked.train.chunk_size = 8
  with pytest.raises(checkpointing.ConfigMismatch, match="train.chunk_size: 0 -> 8"):
    checkpointing.check_same_config("/run", saved, chunked)
  # A field one section deeper (the sampler's): a pose-grouped run saved without it.
  grouped = tiny.get_config()
  grouped.data.sampler.name = "pose_grouped"
  saved = config_io.config_to_dict(grouped)
  del saved["data"]["sampler"]["batch_block"], saved["loss"]["negative_block"]
  checkpointing.check_same_config("/run", saved, grouped)
  grouped.data.sampler.batch_block = 8
  with pytest.raises(checkpointing.ConfigMismatch, match="data.sampler.batch_block: 0 -> 8"):
    checkpointing.check_same_config("/run", saved, grouped)
