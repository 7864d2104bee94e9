"""ResNet, heads and CTTPModel. Full-size models are only traced (eval_shape);
anything that runs uses tiny widths so XLA CPU compiles stay short."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cttp_jax.models import resnet
from cttp_jax.models.cttp import CTTPModel, stack_embeddings
from cttp_jax.models.heads import MLPHead, ProjectionHead
from cttp_jax.models.resnet import ResNet, make_resnet

# 'rbg' keys: initialising even a tiny ResNet with threefry keys costs several
# seconds of XLA CPU compile per model.
RNG = jax.random.key(0, impl='rbg')
# A 2-stage bottleneck ResNet: stage 2 has the strided projection block where
# v1 and v1.5 differ, at a fraction of ResNet-50's compile time.
TINY = dict(stage_sizes=(1, 1), width=4)
X = jnp.asarray(np.random.default_rng(0).normal(size=(4, 16, 16, 3)), jnp.float32)


def shapes_of_init(model, *args, **kwargs):
  return jax.eval_shape(lambda: model.init(RNG, *args, **kwargs))


def num_params(variables) -> int:
  return sum(math.prod(x.shape) for x in jax.tree.leaves(variables['params']))


def init(model, *args, **kwargs):
  return jax.jit(lambda rng, *a: model.init(rng, *a, **kwargs))(RNG, *args)


# ---- ResNet: traced only ----

@pytest.mark.parametrize('name,expected', [
    ('resnet18', 11_176_512), ('resnet34', 21_284_672), ('resnet50', 23_508_032)])
def test_param_count_matches_torchvision_without_fc(name, expected):
  variables = shapes_of_init(make_resnet(name), jnp.zeros((1, 224, 224, 3)), train=False)
  assert num_params(variables) == expected


def test_feature_dim_and_output_shape():
  assert make_resnet('resnet50').feature_dim() == 2048
  assert make_resnet('resnet18').feature_dim() == 512
  assert make_resnet('resnet50', width=16).feature_dim() == 512
  model = make_resnet('resnet50')
  x = jnp.zeros((2, 224, 224, 3))
  variables = shapes_of_init(model, x, train=False)
  h = jax.eval_shape(lambda v: model.apply(v, x, train=False), variables)
  assert h.shape == (2, 2048)


def test_stage_resolutions_match_torchvision():
  model = make_resnet('resnet50')
  x = jnp.zeros((1, 224, 224, 3))
  variables = shapes_of_init(model, x, train=False)
  _, state = jax.eval_shape(
      lambda v: model.apply(v, x, train=False, capture_intermediates=True,
                            mutable=['intermediates']), variables)
  inter = state['intermediates']
  sizes = [inter[f'stage{i}_block1']['__call__'][0].shape for i in range(1, 5)]
  assert sizes == [(1, 56, 56, 256), (1, 28, 28, 512), (1, 14, 14, 1024), (1, 7, 7, 2048)]
  # The small-input stem keeps full resolution into stage 1.
  small = make_resnet('resnet18', small_input_stem=True)
  x = jnp.zeros((1, 32, 32, 3))
  _, state = jax.eval_shape(
      lambda v: small.apply(v, x, train=False, capture_intermediates=True,
                            mutable=['intermediates']),
      shapes_of_init(small, x, train=False))
  assert state['intermediates']['stage1_block1']['__call__'][0].shape == (1, 32, 32, 64)


def test_param_names_for_weight_conversion():
  params = shapes_of_init(make_resnet('resnet50'), jnp.zeros((1, 64, 64, 3)), train=False)['params']
  assert {'stem_conv', 'stem_norm', 'stage1_block1', 'stage4_block3'} <= set(params)
  assert set(params['stage2_block1']) == {
      'conv1', 'conv2', 'conv3', 'norm1', 'norm2', 'norm3', 'proj_conv', 'proj_norm'}
  assert set(params['stage2_block2']) == {'conv1', 'conv2', 'conv3', 'norm1', 'norm2', 'norm3'}
  assert params['stage2_block1']['conv2']['kernel'].shape == (3, 3, 128, 128)


def test_v1_and_v15_have_identical_param_shapes():
  x = jnp.zeros((1, 64, 64, 3))
  v15 = shapes_of_init(make_resnet('resnet50'), x, train=False)
  v1 = shapes_of_init(make_resnet('resnet50', variant='v1'), x, train=False)
  assert jax.tree.map(lambda a: a.shape, v1) == jax.tree.map(lambda a: a.shape, v15)


def test_group_norm_variant_has_same_params_and_no_batch_stats():
  variables = shapes_of_init(make_resnet('resnet50', norm='group'),
                             jnp.zeros((1, 224, 224, 3)), train=False)
  assert num_params(variables) == 23_508_032
  assert 'batch_stats' not in variables


def test_bf16_compute_keeps_float32_params():
  model = make_resnet('resnet18', dtype=jnp.bfloat16)
  x = jnp.zeros((1, 32, 32, 3))
  variables = shapes_of_init(model, x, train=False)
  assert {a.dtype for a in jax.tree.leaves(variables)} == {jnp.dtype(jnp.float32)}
  assert jax.eval_shape(lambda v: model.apply(v, x, train=False), variables).dtype == jnp.bfloat16


def test_bad_names_raise():
  with pytest.raises(ValueError, match="'resnet51'.*resnet50"):
    make_resnet('resnet51')
  x = jnp.zeros((1, 32, 32, 3))
  for field, value in [('block', 'wide'), ('norm', 'layer'), ('variant', 'v2')]:
    with pytest.raises(ValueError, match=f'{field}.*{value}'):
      shapes_of_init(ResNet(stage_sizes=(1,), **{field: value}), x, train=False)


def test_group_count_clamped_to_a_divisor_of_channels():
  assert resnet.largest_divisor_at_most(64, 32) == 32
  assert resnet.largest_divisor_at_most(4, 32) == 4
  assert resnet.largest_divisor_at_most(48, 32) == 24
  assert resnet.largest_divisor_at_most(7, 4) == 1


# ---- ResNet: tiny models that run ----

@pytest.fixture(scope='module')
def tiny_variables():
  return init(make_resnet('resnet50', **TINY), X, train=False)


def test_v1_and_v15_compute_different_functions(tiny_variables):
  h15 = make_resnet('resnet50', **TINY).apply(tiny_variables, X, train=False)
  h1 = make_resnet('resnet50', variant='v1', **TINY).apply(tiny_variables, X, train=False)
  assert h15.shape == h1.shape == (4, 32)
  assert not np.allclose(h15, h1, atol=1e-4)


def test_batch_stats_update_in_train_mode_only(tiny_variables):
  model = make_resnet('resnet50', **TINY)
  _, eval_state = model.apply(tiny_variables, X, train=False, mutable=['batch_stats'])
  jax.tree.map(np.testing.assert_array_equal, eval_state['batch_stats'],
               tiny_variables['batch_stats'])

  _, state = model.apply(tiny_variables, X, train=True,
                         mutable=['batch_stats', 'intermediates'], capture_intermediates=True)
  # flax momentum 0.9 == torch momentum 0.1: new = 0.9 * old + 0.1 * batch.
  stem_out = state['intermediates']['stem_conv']['__call__'][0]
  old_mean = tiny_variables['batch_stats']['stem_norm']['mean']
  np.testing.assert_allclose(state['batch_stats']['stem_norm']['mean'],
                             0.9 * old_mean + 0.1 * stem_out.mean(axis=(0, 1, 2)),
                             rtol=1e-5, atol=1e-7)
  assert not np.allclose(state['batch_stats']['stage2_block1']['norm3']['var'],
                         tiny_variables['batch_stats']['stage2_block1']['norm3']['var'])


def test_materialized_conv_inputs_change_no_value_or_gradient(tiny_variables):
  # `materialize` (a CPU speed-up) divides by a runtime 1: an exact identity.
  def loss_and_grads(materialize):
    model = make_resnet('resnet50', materialize_conv_inputs=materialize, **TINY)

    def loss(params):
      h, _ = model.apply({**tiny_variables, 'params': params}, X, train=True,
                         mutable=['batch_stats'])
      return jnp.sum(h ** 2)

    return jax.jit(jax.value_and_grad(loss))(tiny_variables['params'])

  (loss_on, grads_on), (loss_off, grads_off) = loss_and_grads(True), loss_and_grads(False)
  np.testing.assert_allclose(loss_on, loss_off, rtol=1e-6)
  jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7),
               grads_on, grads_off)


def test_zero_init_residual_zeroes_last_norm_scale():
  params = init(make_resnet('resnet50', zero_init_residual=True, stage_sizes=(1,), width=4),
                X, train=False)['params']
  block = params['stage1_block1']
  np.testing.assert_array_equal(block['norm3']['scale'], 0.0)
  np.testing.assert_array_equal(block['norm1']['scale'], 1.0)
  np.testing.assert_array_equal(block['proj_norm']['scale'], 1.0)


def test_group_norm_variant_runs_per_example():
  model = make_resnet('resnet18', norm='group', small_input_stem=True, stage_sizes=(1,), width=4)
  x = X[:, :8, :8]
  variables = init(model, x, train=False)
  assert set(variables) == {'params'}
  h = model.apply(variables, x, train=True)
  assert h.shape == (4, 4) and np.all(np.isfinite(h))
  # GroupNorm has no batch dependence: one example alone gives the same h.
  np.testing.assert_allclose(model.apply(variables, x[:1], train=True), h[:1], rtol=1e-5, atol=1e-6)


# ---- Heads ----

def test_projection_head_matches_authors_shapes():
  params = jax.eval_shape(lambda: ProjectionHead().init(RNG, jnp.zeros((1, 2048))))['params']
  assert jax.tree.map(lambda a: a.shape, params) == {
      'dense1': {'kernel': (2048, 2048)}, 'dense2': {'kernel': (2048, 64)}}


def test_mlp_head_shapes():
  head = MLPHead(hidden_dims=(256, 256), out_dim=3)
  params = jax.eval_shape(lambda: head.init(RNG, jnp.zeros((1, 2048))))['params']
  assert num_params({'params': params}) == 2048 * 256 + 256 + 256 * 256 + 256 + 256 * 3 + 3
  assert jax.eval_shape(lambda p: head.apply({'params': p}, jnp.zeros((5, 2048))),
                        params).shape == (5, 3)


# ---- CTTPModel ----

ENCODER = dict(name='resnet50', **TINY)
HEAD = dict(head_hidden_dim=8, head_out_dim=4)
# Different per-sensor input statistics, so per-sensor and joint BN disagree.
INPUTS = {'bubble': X, 'gelslim': 3.0 * X[::-1] + 1.0}


@pytest.fixture(scope='module')
def cttp_variables():
  return init(CTTPModel(ENCODER, **HEAD), INPUTS, train=False)


def test_per_sensor_bn_uses_each_sensors_batch(cttp_variables):
  per_sensor = CTTPModel(ENCODER, bn_mode='per_sensor', **HEAD)
  joint = CTTPModel(ENCODER, bn_mode='joint', **HEAD)
  train = lambda m, inputs: m.apply(cttp_variables, inputs, train=True, mutable=['batch_stats'])[0]
  out_per, out_joint = train(per_sensor, INPUTS), train(joint, INPUTS)
  assert not np.allclose(out_per['z']['bubble'], out_joint['z']['bubble'], atol=1e-4)
  # Per-sensor: the bubble features do not depend on the gelslim batch; joint: they do.
  other = {'bubble': X, 'gelslim': -INPUTS['gelslim']}
  np.testing.assert_allclose(train(per_sensor, other)['h']['bubble'], out_per['h']['bubble'],
                             rtol=1e-5, atol=1e-6)
  assert not np.allclose(train(joint, other)['h']['bubble'], out_joint['h']['bubble'], atol=1e-4)
  # Eval mode uses the same running statistics either way.
  evaluate = lambda m: m.apply(cttp_variables, INPUTS, train=False)
  jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6),
               evaluate(per_sensor), evaluate(joint))


def test_embed_matches_call(cttp_variables):
  model = CTTPModel(ENCODER, **HEAD)
  out = model.apply(cttp_variables, INPUTS, train=False)
  for sensor in model.sensors:
    h, z = model.apply(cttp_variables, INPUTS[sensor], sensor, method=CTTPModel.embed)
    np.testing.assert_allclose(h, out['h'][sensor], rtol=1e-6)
    np.testing.assert_allclose(z, out['z'][sensor], rtol=1e-6)
  assert out['temperature'] == np.float32(0.5)
  assert stack_embeddings(out['z'], model.sensors).shape == (4, 2, 4)


def test_shared_and_separate_encoder_param_trees():
  shared = shapes_of_init(CTTPModel(ENCODER, **HEAD), INPUTS, train=False)
  separate = shapes_of_init(CTTPModel(ENCODER, share_encoder=False, **HEAD), INPUTS, train=False)
  assert set(shared['params']) == {'encoder', 'head'}
  assert set(separate['params']) == {'encoder_bubble', 'encoder_gelslim', 'head'}
  assert set(separate['batch_stats']) == {'encoder_bubble', 'encoder_gelslim'}
  shape_tree = lambda t: jax.tree.map(lambda a: a.shape, t)
  assert shape_tree(separate['params']['encoder_gelslim']) == shape_tree(shared['params']['encoder'])
  with pytest.raises(ValueError, match='joint.*share_encoder'):
    shapes_of_init(CTTPModel(ENCODER, share_encoder=False, bn_mode='joint', **HEAD),
                   INPUTS, train=False)


def test_three_sensors():
  model = CTTPModel(ENCODER, sensors=('bubble', 'gelslim', 'digit'), share_encoder=False, **HEAD)
  inputs = {**INPUTS, 'digit': X}
  variables = shapes_of_init(model, inputs, train=False)
  z = jax.eval_shape(
      lambda v: stack_embeddings(model.apply(v, inputs, train=False)['z'], model.sensors),
      variables)
  assert z.shape == (4, 3, 4)


def test_sensor_errors_name_the_sensor():
  model = CTTPModel(ENCODER, **HEAD)
  with pytest.raises(ValueError, match='gelslim'):
    shapes_of_init(model, {'bubble': X}, train=False)
  with pytest.raises(ValueError, match='tactip'):
    shapes_of_init(model, {**INPUTS, 'tactip': X}, train=False)
  variables = shapes_of_init(model, INPUTS, train=False)
  with pytest.raises(ValueError, match='tactip'):
    jax.eval_shape(lambda v: model.apply(v, X, 'tactip', method=CTTPModel.embed), variables)


def test_learnable_temperature_is_a_clipped_param():
  fixed = shapes_of_init(CTTPModel(ENCODER, **HEAD), INPUTS, train=False)
  assert 'log_temperature' not in fixed['params']
  model = CTTPModel(ENCODER, learnable_temperature=True, init_temperature=0.3, **HEAD)
  variables = shapes_of_init(model, INPUTS, train=False)
  assert variables['params']['log_temperature'].shape == ()

  def temperature(log_t):
    return model.apply({'params': {'log_temperature': log_t}}, method=CTTPModel.temperature)

  np.testing.assert_allclose(temperature(jnp.log(0.3)), 0.3, rtol=1e-6)
  np.testing.assert_allclose(temperature(jnp.log(100.0)), 1.0)
  np.testing.assert_allclose(temperature(jnp.log(1e-4)), 0.01)
  np.testing.assert_allclose(jax.grad(temperature)(jnp.log(0.3)), 0.3, rtol=1e-6)
  with pytest.raises(ValueError, match='temperature'):
    shapes_of_init(CTTPModel(ENCODER, init_temperature=2.0, **HEAD), INPUTS, train=False)


def test_model_with_dict_config_is_hashable():
  # jax.jit(static_argnums=...) and nn.jit hash modules; a dict field would not hash.
  model = CTTPModel({'name': 'resnet18', 'stage_sizes': [1, 1]})
  assert hash(model) == hash(CTTPModel({'name': 'resnet18', 'stage_sizes': (1, 1)}))
  with pytest.raises(ValueError, match="'name'"):
    shapes_of_init(CTTPModel({'width': 4}, **HEAD), INPUTS, train=False)


def test_per_sensor_running_stats_are_kept_and_used_per_sensor():
  """apply_model keeps one set of running statistics per sensor, and each
  sensor is embedded with its own set at evaluation."""
  from cttp_jax.models import cttp as cttp_lib
  encoder = dict(name='resnet50', **TINY)
  model = cttp_lib.CTTPModel(encoder=encoder, head_hidden_dim=8, head_out_dim=4,
                             bn_running='per_sensor')
  rng = np.random.default_rng(0)
  inputs = {'bubble': jnp.asarray(rng.normal(size=(4, 16, 16, 3)), jnp.float32),
            'gelslim': jnp.asarray(5 + 3 * rng.normal(size=(4, 16, 16, 3)), jnp.float32)}
  variables = init(model, inputs, train=False)
  stats = cttp_lib.init_batch_stats(model, variables['batch_stats'])
  assert set(stats) == {'bubble', 'gelslim'}
  _, new_stats = cttp_lib.apply_model(model, variables['params'], stats, inputs, train=True)
  leaf = lambda s: jax.tree.leaves(new_stats[s])[0]
  assert not np.allclose(leaf('bubble'), leaf('gelslim'))  # Different inputs, different stats.
  # Each sensor's running mean only saw that sensor: same as a lone apply.
  _, alone = model.apply({'params': variables['params'], 'batch_stats': variables['batch_stats']},
                         inputs['gelslim'], 'gelslim', True, method=cttp_lib.CTTPModel.embed,
                         mutable=['batch_stats'])
  for a, b in zip(jax.tree.leaves(alone['batch_stats']), jax.tree.leaves(new_stats['gelslim'])):
    np.testing.assert_allclose(a, b, rtol=1e-6)
  with pytest.raises(ValueError, match="needs bn_mode='per_sensor'"):
    shapes_of_init(cttp_lib.CTTPModel(encoder=encoder, bn_mode='joint', bn_running='per_sensor'),
                   inputs, train=False)
