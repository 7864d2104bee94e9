"""BatchNorm statistics modes. `recalibrated` is checked against numpy moments
of each BatchNorm's input, read back through flax's own capture of the conv
outputs that feed it; `shared` against sets averaged here; `per_sensor`
against the encoder as loaded."""

from flax import traverse_util
import jax
import numpy as np
import pytest

from cttp_jax import inference
from cttp_jax.configs import loader
from cttp_jax.configs import tiny
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.training import state as state_lib
from cttp_jax.evaluation import bn_stats, encoders, features
from cttp_jax.models import convert, resnet
from cttp_jax.models import cttp as cttp_lib

S = 16
RNG = np.random.default_rng(0)
# Sensors with different statistics, so their recalibrated sets differ.
IMAGES = {'bubble': RNG.normal(size=(40, S, S, 3)).astype(np.float32),
          'gelslim': (1.0 + 3.0 * RNG.normal(size=(40, S, S, 3))).astype(np.float32)}
FEEDS = {'stem_norm': 'stem_conv', 'norm1': 'conv1', 'norm2': 'conv2', 'proj_norm': 'proj_conv'}


def _tiny_resnet_encoder():
  """The ImageNet baseline's code path with a tiny random ResNet."""
  model = resnet.make_resnet('resnet18', width=4, small_input_stem=True, stage_sizes=(1, 1))
  variables = jax.jit(lambda x: model.init(jax.random.key(1, impl='rbg'), x, train=False))(
      IMAGES['bubble'][:1])
  meta = convert.metadata_for('torchvision')
  return encoders.imagenet_from_variables(model, variables['params'], variables['batch_stats'],
                                          meta, S)


def _conv_outputs(encoder, stats, x, sensor, train=False):
  """{conv path: output [N, H, W, C]} of a forward (train: flax's train-mode
  BatchNorm, batch statistics), read with flax's capture_intermediates on the
  encoder's module itself."""
  forward = encoder.bn_forward
  keep = dict(capture_intermediates=lambda module, _: isinstance(module, resnet.Conv),
              mutable=['intermediates', 'batch_stats'] if train else ['intermediates'])
  variables = {'params': encoder.variables['params'], 'batch_stats': stats}
  if isinstance(forward, inference.CTTPForward):
    apply = lambda v, x: forward.model.apply(v, x, sensor, train,
                                             method=cttp_lib.CTTPModel.embed, **keep)
  else:  # The ImageNet path: torchvision normalisation, so the input map is x itself.
    apply = lambda v, x: forward.model.apply(v, x, train=train, **keep)
  _, state = jax.jit(apply)(variables, x)
  flat = traverse_util.flatten_dict(state['intermediates'])
  return {path[:-1]: np.asarray(out[0], np.float64) for path, out in flat.items()}


def _per_sensor_run(bn_running='per_sensor', share_encoder=True):
  """A tiny CTTP 'run' whose two sensors' running statistics differ."""
  config = tiny.get_config()
  config.model.bn_running = bn_running
  config.model.share_encoder = share_encoder
  model = state_lib.create_model(config)
  state = state_lib.init_state(model, state_lib.make_optimizer(config, total_steps=1), config)
  rng = np.random.default_rng(3)
  perturb = lambda tree: jax.tree_util.tree_map_with_path(
      lambda p, a: (rng.uniform(0.2, 3.0, a.shape) if p[-1].key == 'var'
                    else rng.normal(size=a.shape)).astype(np.float32), tree)
  stats = state.batch_stats
  stats = {s: perturb(stats[s]) for s in stats} if bn_running == 'per_sensor' else perturb(stats)
  return inference.TrainedEncoder(model=model, variables={'params': state.params,
                                                          'batch_stats': stats},
                                  config=config, step=0, workdir='/tmp/not_a_run')


@pytest.mark.parametrize('make', [lambda: encoders.random_init(tiny.get_config(), seed=0),
                                  _tiny_resnet_encoder], ids=['cttp_resnet', 'imagenet_path'])
def test_layerwise_stats_are_population_moments_of_eval_mode_inputs(make):
  encoder = make()
  net = encoder.batch_norm()
  # 40 images in batches of 16: the padded last batch must not count.
  recal = bn_stats.recalibrate(net, IMAGES, batch_size=16, method='layerwise')
  for sensor, x in IMAGES.items():
    paths = bn_stats.layer_paths(net, sensor, x.shape[1:])
    assert len(paths) == 6
    convs = _conv_outputs(encoder, recal[sensor], x, sensor)
    for path in paths:
      layer = recal[sensor]
      for key in path:
        layer = layer[key]
      inputs = convs[path[:-1] + (FEEDS[path[-1]],)]
      np.testing.assert_allclose(layer['mean'], inputs.mean(axis=(0, 1, 2)), rtol=2e-4,
                                 atol=2e-5, err_msg=str(path))
      np.testing.assert_allclose(layer['var'], inputs.var(axis=(0, 1, 2)), rtol=2e-4,
                                 err_msg=str(path))
      assert not np.allclose(layer['var'], 1.0)  # Not the initial statistics.


@pytest.mark.parametrize('make', [lambda: encoders.random_init(tiny.get_config(), seed=0),
                                  _tiny_resnet_encoder], ids=['cttp_resnet', 'imagenet_path'])
def test_train_pass_stats_are_population_moments_of_train_mode_inputs(make):
  encoder = make()
  net = encoder.batch_norm()
  # 40 images in batches of about 16: 3 batches of 14, 13 and 13 rows, two padded.
  recal = bn_stats.recalibrate(net, IMAGES, batch_size=16)
  batches = np.array_split(np.random.default_rng(0).permutation(40), 3)  # As documented.
  for sensor, x in IMAGES.items():
    # Reference: flax's train-mode forward on each batch's rows alone (no padding).
    convs = {}
    for rows in batches:
      out = _conv_outputs(encoder, net.sensor_stats[sensor], x[rows], sensor, train=True)
      for path, value in out.items():
        convs.setdefault(path, []).append(value)
    for path in bn_stats.layer_paths(net, sensor, x.shape[1:]):
      layer = recal[sensor]
      for key in path:
        layer = layer[key]
      inputs = np.concatenate(convs[path[:-1] + (FEEDS[path[-1]],)])
      np.testing.assert_allclose(layer['mean'], inputs.mean(axis=(0, 1, 2)), rtol=2e-4,
                                 atol=2e-5, err_msg=str(path))
      np.testing.assert_allclose(layer['var'], inputs.var(axis=(0, 1, 2)), rtol=2e-4,
                                 err_msg=str(path))


def test_shared_is_the_mean_of_the_per_sensor_sets():
  run = _per_sensor_run()
  stats = run.variables['batch_stats']
  shared = bn_stats.with_bn_stats(run, 'shared')
  mean_set = jax.tree.map(lambda a, b: (np.float64(a) + np.float64(b)) / 2,
                          stats['bubble'], stats['gelslim'])
  for sensor in ('bubble', 'gelslim'):
    jax.tree.map(lambda got, want: np.testing.assert_allclose(got, want, rtol=1e-6),
                 shared.variables['batch_stats'][sensor], mean_set)
  # Embedding under 'shared' is the model applied with the averaged set.
  x = IMAGES['gelslim'][:8]
  want = run.model.apply({'params': run.variables['params'], 'batch_stats': mean_set}, x,
                         'gelslim', method=type(run.model).embed)
  np.testing.assert_allclose(shared.embed(x, 'gelslim', 8)[1], want[1], rtol=1e-5, atol=1e-6)
  assert shared.identity()['bn_stats'] == 'shared' and 'bn_stats' not in run.identity()
  assert bn_stats.bn_stats_mode(run) == 'per_sensor'
  assert bn_stats.bn_stats_mode(shared) == 'shared'


def test_per_sensor_is_unchanged_and_shared_runs_stay_shared():
  run = _per_sensor_run()
  kept = bn_stats.with_bn_stats(run, 'per_sensor')
  x = IMAGES['bubble'][:8]
  for sensor in ('bubble', 'gelslim'):
    own = {'params': run.variables['params'], 'batch_stats': run.variables['batch_stats'][sensor]}
    want = run.model.apply(own, x, sensor, method=type(run.model).embed)
    np.testing.assert_array_equal(kept.embed(x, sensor, 8)[0], run.embed(x, sensor, 8)[0])
    np.testing.assert_allclose(kept.embed(x, sensor, 8)[0], want[0], rtol=1e-6, atol=1e-7)
  assert kept.identity() == {**run.identity(), 'bn_stats': 'per_sensor'}  # Keys the cache.
  # A run with one set: 'shared' changes nothing, 'per_sensor' does not apply.
  one = _per_sensor_run('shared')
  assert bn_stats.available_modes(one) == ('shared', 'recalibrated')
  np.testing.assert_array_equal(bn_stats.with_bn_stats(one, 'shared').embed(x, 'gelslim', 8)[0],
                                one.embed(x, 'gelslim', 8)[0])
  with pytest.raises(ValueError, match="'per_sensor' does not apply"):
    bn_stats.with_bn_stats(one, 'per_sensor')


def test_shared_keeps_layers_only_one_sensor_calls():
  run = _per_sensor_run(share_encoder=False)  # One encoder per sensor.
  shared = bn_stats.with_bn_stats(run, 'shared')
  x = IMAGES['bubble'][:8]
  for sensor in ('bubble', 'gelslim'):
    np.testing.assert_array_equal(shared.embed(x, sensor, 8)[0], run.embed(x, sensor, 8)[0])


def test_modes_that_do_not_apply_are_refused():
  t3 = loader.load_config(loader.config_path('t3') + ':size=tiny')
  t3_encoder = encoders.t3({}, dict(t3.model.to_dict(), image_size=t3.data.image_size), 'mae', {})
  assert bn_stats.bn_stats_mode(t3_encoder) == 'none'
  assert bn_stats.with_bn_stats(t3_encoder, 'none') is t3_encoder
  with pytest.raises(ValueError, match='t3_mae'):
    bn_stats.with_bn_stats(t3_encoder, 'recalibrated')
  ri = encoders.random_init(tiny.get_config(), seed=0)
  assert bn_stats.bn_stats_mode(ri) == 'shared'
  with pytest.raises(ValueError, match='resnet_ri'):
    bn_stats.with_bn_stats(ri, 'per_sensor')
  with pytest.raises(ValueError, match='need the dataset'):
    bn_stats.with_bn_stats(ri, 'recalibrated')
  with pytest.raises(ValueError, match='method'):
    bn_stats.recalibrate(ri.batch_norm(), IMAGES, method='ema')
  with pytest.raises(ValueError, match='already evaluated'):
    bn_stats.with_bn_stats(bn_stats.with_bn_stats(ri, 'shared'), 'shared')


def test_recalibrated_on_the_train_split(tiny_dataset_dir):
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  ri = encoders.random_init(tiny.get_config(), seed=0)
  recal = bn_stats.with_bn_stats(ri, 'recalibrated', ds, batch_size=32)
  images = bn_stats.split_images(ds, 'train', ri.image_size)
  assert len(images['bubble']) == ds.num_examples('train')
  net = recal.batch_norm()
  assert net.mode == 'recalibrated' and recal.identity()['bn_stats'] == 'recalibrated'
  assert recal.identity()['bn_stats_detail'] == {'split': 'train', 'method': 'train_pass',
                                                 'batch_size': 32}
  path = bn_stats.layer_paths(net, 'gelslim', images['gelslim'].shape[1:])[0]
  stem = net.sensor_stats['gelslim'][path[0]][path[1]]
  # The first layer's input depends on no other statistics: the stem conv of the images.
  conv = _conv_outputs(ri, ri.variables['batch_stats']['gelslim'], images['gelslim'],
                       'gelslim')[('encoder', 'stem_conv')]
  np.testing.assert_allclose(stem['var'], conv.var(axis=(0, 1, 2)), rtol=2e-4)
  assert features.cache_key(recal, ds, 'train') != features.cache_key(ri, ds, 'train')
