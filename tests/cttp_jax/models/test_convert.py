"""ImageNet weight conversion. Keras runs for real: a random-weight ResNet50,
saved as ImageNet's file formats, converted by the CLI and compared on pooled
features. torchvision is checked against a shape table written here from the
architecture and, with torch, against a plain-torch forward pass."""

import json
import os

import jax
import numpy as np
import pytest

from cttp_jax.cli import convert_weights
from cttp_jax.models import convert
from cttp_jax.models.resnet import make_resnet

RNG = np.random.default_rng(0)
# Images as the baselines hold them: RGB in [0, 1], NHWC. At 96x96 the pooled
# map is 3x3; at 64x64 (2x2) float32 noise alone reaches ~7e-5 of the 1e-4.
SIZE = 96
X = RNG.uniform(size=(2, SIZE, SIZE, 3)).astype(np.float32)
TOL = 1e-4
# BN scale range of each block's last norm (and its projection's). Trained
# ResNets keep these small; at U(0.5, 1.5) features grow ~4x and the float32
# noise of both implementations (~2.5e-4 each against float64) with them.
LAST_NORM_SCALE = (0.1, 0.4)


@pytest.fixture(scope='module')
def apply_fns():
  """One jitted forward per variant, shared by every test (one compile each)."""
  fns = {}

  def get(source):
    if source not in fns:
      model = make_resnet('resnet50', **convert.MODEL_KWARGS[source])
      fns[source] = jax.jit(lambda p, s, x: model.apply(
          {'params': p, 'batch_stats': s}, x, train=False))
    return fns[source]
  return get


def assert_trees_equal(a, b):
  assert jax.tree.structure(a) == jax.tree.structure(b)
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    np.testing.assert_array_equal(x, y)


# ---- Keras ----

try:
  import keras
except ImportError:  # the torchvision tests below need no Keras
  keras = None
needs_keras = pytest.mark.skipif(keras is None, reason='needs keras (tensorflow-cpu)')


def randomise_keras_resnet(model):
  """Random conv biases and BN affine params, then moving stats calibrated on a
  batch (so activations stay O(1) through 16 blocks) and perturbed (so they are
  not batch stats). Calibration: momentum 0 makes one training-mode call
  copy the batch mean/variance into the moving stats."""
  rng = np.random.default_rng(1)
  bns = []
  for layer in model.layers:
    if isinstance(layer, keras.layers.Conv2D):
      layer.bias.assign(rng.normal(0, 0.5, layer.bias.shape).astype(np.float32))
    elif isinstance(layer, keras.layers.BatchNormalization):
      lo, hi = LAST_NORM_SCALE if layer.name.endswith(('_3_bn', '_0_bn')) else (0.5, 1.5)
      layer.gamma.assign(rng.uniform(lo, hi, layer.gamma.shape).astype(np.float32))
      layer.beta.assign(rng.normal(0, 0.2, layer.beta.shape).astype(np.float32))
      layer.momentum = 0.0
      bns.append(layer)
  x = keras.applications.resnet50.preprocess_input(255 * rng.uniform(size=(8, SIZE, SIZE, 3)))
  model(x.astype(np.float32), training=True)
  for layer in bns:
    mean, var = (keras.ops.convert_to_numpy(v) for v in (layer.moving_mean, layer.moving_variance))
    layer.moving_mean.assign(mean + 0.1 * np.sqrt(var) * rng.normal(size=mean.shape))
    layer.moving_variance.assign(var * rng.uniform(0.8, 1.25, var.shape))
  return model


@pytest.fixture(scope='module')
def keras_resnet():
  """Random ResNet50 (no top) and its pooled features on X.

  Keras' side gets its own preprocessing, preprocess_input ('caffe': RGB->BGR
  on 0..255 values, ImageNet BGR mean subtracted, no std), so the test also
  checks the normalisation metadata the converter writes for our side."""
  keras.utils.set_random_seed(0)  # the kernel initialisers draw from it
  model = keras.applications.ResNet50(weights=None, include_top=False,
                                      input_shape=(SIZE, SIZE, 3))
  randomise_keras_resnet(model)
  x_keras = keras.applications.resnet50.preprocess_input(255 * X.copy())
  features = np.mean(keras.ops.convert_to_numpy(model(x_keras, training=False)), axis=(1, 2))
  return model, x_keras, features


def save_legacy_weights_h5(model, path):
  """The format of keras.applications' downloaded *_notop.h5 (Keras 2 weights)."""
  import h5py
  legacy = pytest.importorskip('keras.src.legacy.saving.legacy_h5_format')
  with h5py.File(path, 'w') as f:
    legacy.save_weights_to_hdf5_group(f, model)


@needs_keras
@pytest.mark.parametrize('fmt', ['notop.h5', 'model.keras', 'model.weights.h5'])
def test_keras_pooled_features_match(keras_resnet, apply_fns, tmp_path, fmt):
  model, x_keras, want = keras_resnet
  path = str(tmp_path / fmt)
  if fmt == 'notop.h5':
    save_legacy_weights_h5(model, path)
  elif fmt == 'model.keras':
    model.save(path)
  else:
    model.save_weights(path)
  out = str(tmp_path / 'converted')
  meta = convert_weights.main(['--source', 'keras', '--in', path, '--out', out])
  assert meta['source'] == 'keras'

  params, batch_stats, meta = convert.load_converted(out)
  assert meta['model_kwargs'] == {'variant': 'v1', 'norm_epsilon': 1.001e-5}
  assert meta['input_normalisation']['channel_order'] == 'RGB'
  assert json.load(open(os.path.join(out, 'metadata', 'metadata')))['source'] == 'keras'
  x_ours = np.asarray(convert.normalise_input(X, meta['input_normalisation']))
  got = np.asarray(apply_fns('keras')(params, batch_stats, x_ours))
  assert np.abs(want).mean() > 0.1  # a meaningful scale for the tolerance
  diff = np.abs(got - want).max()
  print(f'{fmt}: max abs diff {diff:.2e}, mean |feature| {np.abs(want).mean():.3f}')
  assert diff < TOL


@needs_keras
def test_keras_keep_bgr_takes_keras_input_unchanged(keras_resnet, apply_fns):
  model, x_keras, want = keras_resnet
  params, batch_stats = convert.keras_resnet50_to_flax(model, bgr_to_rgb=False)
  norm = convert.metadata_for('keras', bgr_to_rgb=False)['input_normalisation']
  np.testing.assert_allclose(convert.normalise_input(X, norm), x_keras, atol=1e-4)
  got = np.asarray(apply_fns('keras')(params, batch_stats, x_keras))
  assert np.abs(got - want).max() < TOL


@needs_keras
def test_keras_file_with_classifier_converts_to_the_same_params(keras_resnet, tmp_path):
  notop, _, _ = keras_resnet
  top = keras.applications.ResNet50(weights=None, include_top=True, input_shape=(SIZE, SIZE, 3))
  for layer in notop.layers:
    if layer.weights:
      top.get_layer(layer.name).set_weights(layer.get_weights())
  path = str(tmp_path / 'top.h5')
  save_legacy_weights_h5(top, path)
  assert_trees_equal(convert.keras_resnet50_to_flax(path), convert.keras_resnet50_to_flax(notop))


@needs_keras
def test_keras_bias_folds_into_moving_mean(keras_resnet):
  model, _, _ = keras_resnet
  _, batch_stats = convert.keras_resnet50_to_flax(model)
  conv, bn = model.get_layer('conv3_block2_2_conv'), model.get_layer('conv3_block2_2_bn')
  want = keras.ops.convert_to_numpy(bn.moving_mean) - keras.ops.convert_to_numpy(conv.bias)
  np.testing.assert_allclose(batch_stats['stage2_block2']['norm2']['mean'], want, rtol=1e-6)


@needs_keras
def test_keras_unmapped_layer_is_named(keras_resnet):
  notop, _, _ = keras_resnet
  inputs = keras.Input((SIZE, SIZE, 3))
  x = keras.layers.Dense(7, name='extra_head')(notop(inputs))
  with pytest.raises(convert.ConversionError, match='extra_head'):
    convert.keras_resnet50_to_flax(keras.Model(inputs, x))


@needs_keras
def test_cli_errors_name_the_file(tmp_path, capsys):
  missing = str(tmp_path / 'nope.h5')
  with pytest.raises(SystemExit):
    convert_weights.main(['--source', 'keras', '--in', missing, '--out', str(tmp_path / 'o')])
  assert missing in capsys.readouterr().err
  junk = tmp_path / 'junk.h5'
  junk.write_text('not hdf5')
  with pytest.raises(SystemExit):
    convert_weights.main(['--source', 'keras', '--in', str(junk), '--out', str(tmp_path / 'o')])
  assert 'junk.h5' in capsys.readouterr().err
  wrong_suffix = tmp_path / 'weights.bin'
  wrong_suffix.write_text('x')
  with pytest.raises(convert.ConversionError, match='weights.bin'):
    convert.keras_resnet50_to_flax(str(wrong_suffix))
  assert not (tmp_path / 'o').exists()


# ---- torchvision ----

def torchvision_resnet50_shapes() -> dict[str, tuple[int, ...]]:
  """torchvision resnet50().state_dict() shapes, from the architecture: a 7x7
  stem of 64, then 3/4/6/3 bottlenecks of width 64/128/256/512 with 4x
  expansion, a 1x1 projection in each stage's first block, and a 1000-way fc."""
  def bn(name, c):
    return {f'{name}.weight': (c,), f'{name}.bias': (c,), f'{name}.running_mean': (c,),
            f'{name}.running_var': (c,), f'{name}.num_batches_tracked': ()}
  shapes = {'conv1.weight': (64, 3, 7, 7), **bn('bn1', 64)}
  c_in = 64
  for i, (blocks, width) in enumerate([(3, 64), (4, 128), (6, 256), (3, 512)], start=1):
    for j in range(blocks):
      p = f'layer{i}.{j}'
      shapes.update({f'{p}.conv1.weight': (width, c_in, 1, 1), **bn(f'{p}.bn1', width),
                     f'{p}.conv2.weight': (width, width, 3, 3), **bn(f'{p}.bn2', width),
                     f'{p}.conv3.weight': (4 * width, width, 1, 1), **bn(f'{p}.bn3', 4 * width)})
      if j == 0:
        shapes.update({f'{p}.downsample.0.weight': (4 * width, c_in, 1, 1),
                       **bn(f'{p}.downsample.1', 4 * width)})
      c_in = 4 * width
  shapes.update({'fc.weight': (1000, 2048), 'fc.bias': (1000,)})
  return shapes


def random_state_dict(seed=0) -> dict[str, np.ndarray]:
  rng = np.random.default_rng(seed)
  sd = {}
  for k, shape in torchvision_resnet50_shapes().items():
    if k.endswith('num_batches_tracked'):
      sd[k] = np.array(100, np.int64)
    elif len(shape) == 4:  # conv: He-normal over fan-in
      sd[k] = rng.normal(0, np.sqrt(2 / np.prod(shape[1:])), shape).astype(np.float32)
    elif k.endswith(('bn3.weight', 'downsample.1.weight')):
      sd[k] = rng.uniform(*LAST_NORM_SCALE, shape).astype(np.float32)
    elif k.endswith(('.weight', 'running_var')):
      sd[k] = rng.uniform(0.5, 1.5, shape).astype(np.float32)
    else:
      sd[k] = rng.normal(0, 0.2, shape).astype(np.float32)
  return sd


def test_torchvision_shape_table_is_resnet50():
  shapes = torchvision_resnet50_shapes()
  assert len(shapes) == 320  # 53 convs, 53 BNs x 5, fc weight + bias
  trainable = [s for k, s in shapes.items()
               if not k.endswith(('running_mean', 'running_var', 'num_batches_tracked'))]
  assert sum(int(np.prod(s)) for s in trainable) == 25_557_032


def test_torchvision_maps_every_key_onto_our_tree():
  sd = random_state_dict()
  params, batch_stats = convert.torchvision_resnet50_to_flax(sd)
  model = make_resnet('resnet50', variant='v1.5')
  want = jax.eval_shape(lambda: model.init(jax.random.key(0, impl='rbg'),
                                           np.zeros((1, 64, 64, 3), np.float32), train=False))
  got = jax.eval_shape(lambda: {'params': params, 'batch_stats': batch_stats})
  assert jax.tree.structure(got) == jax.tree.structure(want)
  assert jax.tree.map(lambda a: (a.shape, a.dtype), got) == jax.tree.map(lambda a: (a.shape, a.dtype), want)
  # Spot checks of the layout: OIHW -> HWIO, BN names, block index + 1.
  np.testing.assert_array_equal(params['stem_conv']['kernel'],
                                sd['conv1.weight'].transpose(2, 3, 1, 0))
  np.testing.assert_array_equal(params['stage3_block1']['proj_conv']['kernel'][0, 0],
                                sd['layer3.0.downsample.0.weight'][:, :, 0, 0].T)
  np.testing.assert_array_equal(params['stage4_block3']['norm2']['scale'], sd['layer4.2.bn2.weight'])
  np.testing.assert_array_equal(batch_stats['stage2_block4']['norm3']['var'],
                                sd['layer2.3.bn3.running_var'])
  np.testing.assert_array_equal(batch_stats['stage1_block1']['proj_norm']['mean'],
                                sd['layer1.0.downsample.1.running_mean'])


def test_torchvision_missing_extra_and_misshaped_keys_are_named():
  sd = random_state_dict()
  del sd['layer3.2.bn2.running_var']
  with pytest.raises(convert.ConversionError, match=r'layer3\.2\.bn2\.running_var'):
    convert.torchvision_resnet50_to_flax(sd, where='my.pth')
  sd = random_state_dict()
  sd['layer5.0.conv1.weight'] = np.zeros((1, 1, 1, 1), np.float32)
  with pytest.raises(convert.ConversionError, match=r'my\.pth[\s\S]*layer5\.0\.conv1\.weight'):
    convert.torchvision_resnet50_to_flax(sd, where='my.pth')
  sd = random_state_dict()
  sd['layer1.0.conv2.weight'] = sd['layer1.0.conv2.weight'][:, :, :1, :1]
  with pytest.raises(convert.ConversionError,
                     match=r'shape mismatches.*layer1\.0\.conv2\.weight.*got \(1, 1, 64, 64\)'):
    convert.torchvision_resnet50_to_flax(sd)


# ---- torchvision, with torch: an independent forward pass ----

def torch_resnet50(sd, x, calibrate=False):
  """ResNet-50 v1.5 written from the state dict with torch.nn.functional.
  calibrate=True normalises with batch stats and, with momentum 1, copies them
  into the running stats (in place), which keeps random-weight activations O(1)."""
  import torch.nn.functional as F

  def bn(y, p):
    return F.batch_norm(y, sd[f'{p}.running_mean'], sd[f'{p}.running_var'], sd[f'{p}.weight'],
                        sd[f'{p}.bias'], training=calibrate, momentum=1.0, eps=1e-5)
  x = F.relu(bn(F.conv2d(x, sd['conv1.weight'], stride=2, padding=3), 'bn1'))
  x = F.max_pool2d(x, 3, stride=2, padding=1)
  for i, blocks in enumerate((3, 4, 6, 3), start=1):
    for j in range(blocks):
      p, s = f'layer{i}.{j}', (2 if i > 1 and j == 0 else 1)
      y = F.relu(bn(F.conv2d(x, sd[f'{p}.conv1.weight']), f'{p}.bn1'))
      y = F.relu(bn(F.conv2d(y, sd[f'{p}.conv2.weight'], stride=s, padding=1), f'{p}.bn2'))
      y = bn(F.conv2d(y, sd[f'{p}.conv3.weight']), f'{p}.bn3')
      short = x if j else bn(F.conv2d(x, sd[f'{p}.downsample.0.weight'], stride=s),
                             f'{p}.downsample.1')
      x = F.relu(y + short)
  return x.mean(dim=(2, 3))


def test_torchvision_outputs_match_plain_torch(apply_fns, tmp_path):
  torch = pytest.importorskip('torch')
  sd = {k: torch.from_numpy(v) for k, v in random_state_dict(seed=2).items()}
  x = convert.normalise_input(X, convert.INPUT_NORMALISATION['torchvision'])
  x = torch.from_numpy(np.asarray(x).transpose(0, 3, 1, 2).copy())  # NCHW
  calib = convert.normalise_input(RNG.uniform(size=(8, SIZE, SIZE, 3)),
                                  convert.INPUT_NORMALISATION['torchvision'])
  with torch.no_grad():
    torch_resnet50(sd, torch.from_numpy(np.asarray(calib).transpose(0, 3, 1, 2).copy()),
                   calibrate=True)
    want = torch_resnet50(sd, x).numpy()
  path = str(tmp_path / 'resnet50.pth')
  torch.save(sd, path)
  out = str(tmp_path / 'converted')
  meta = convert_weights.main(['--source', 'torchvision', '--in', path, '--out', out])
  assert meta['source'] == 'torchvision'
  params, batch_stats, meta = convert.load_converted(out)
  assert meta['model_kwargs'] == {'variant': 'v1.5', 'norm_epsilon': 1e-5}
  x_ours = convert.normalise_input(X, meta['input_normalisation'])
  got = np.asarray(apply_fns('torchvision')(params, batch_stats, x_ours))
  assert np.abs(want).mean() > 0.1
  diff = np.abs(got - want).max()
  print(f'torch: max abs diff {diff:.2e}, mean |feature| {np.abs(want).mean():.3f}')
  assert diff < TOL


def test_torch_file_errors(tmp_path, capsys):
  torch = pytest.importorskip('torch')
  bad = tmp_path / 'bad.pth'
  bad.write_text('not a torch file')
  with pytest.raises(SystemExit):
    convert_weights.main(['--source', 'torchvision', '--in', str(bad),
                          '--out', str(tmp_path / 'o')])
  assert 'bad.pth' in capsys.readouterr().err
  sd = {k: torch.from_numpy(v) for k, v in random_state_dict().items()}
  del sd['layer2.1.conv3.weight']
  path = str(tmp_path / 'partial.pth')
  torch.save({'state_dict': sd}, path)  # a wrapped training checkpoint
  with pytest.raises(SystemExit):
    convert_weights.main(['--source', 'torchvision', '--in', path, '--out', str(tmp_path / 'o')])
  err = capsys.readouterr().err
  assert 'partial.pth' in err and 'layer2.1.conv3.weight' in err
