"""The ImageNet baseline's input map, written out here with the published
ImageNet constants, and its code path with converted random ResNet-50 weights."""

import jax
import numpy as np
import pytest

from cttp_jax.evaluation import bn_stats, encoders
from cttp_jax.models import convert, resnet

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406])  # RGB, pixels in [0, 1].
IMAGENET_STD = np.array([0.229, 0.224, 0.225])
CAFFE_MEAN_RGB = np.array([123.68, 116.779, 103.939])  # Keras 'caffe' mode, 0..255.
# Sensor z-scores as wide as the GelSlim diff's (about -10 to +11 sd).
X = np.linspace(-10.0, 11.0, 2 * 8 * 8 * 3).reshape(2, 8, 8, 3).astype(np.float32)


def test_standardised_map_passes_z_scores_through():
  tv = convert.INPUT_NORMALISATION['torchvision']
  np.testing.assert_allclose(encoders.imagenet_input(X, tv), X, atol=2e-5)
  keras = convert.INPUT_NORMALISATION['keras']
  want = 255.0 * (IMAGENET_MEAN + IMAGENET_STD * X) - CAFFE_MEAN_RGB
  np.testing.assert_allclose(encoders.imagenet_input(X, keras), want, rtol=1e-5, atol=1e-3)
  bgr = encoders.imagenet_input(X, convert.INPUT_NORMALISATION['keras_bgr'])
  np.testing.assert_allclose(bgr, want[..., ::-1], rtol=1e-5, atol=1e-3)


def test_clip_map_saturates_beyond_two_sd():
  tv = convert.INPUT_NORMALISATION['torchvision']
  clipped = np.asarray(encoders.imagenet_input(X, tv, 'clip'))
  pixels = np.clip(0.5 + 0.25 * X, 0.0, 1.0)
  np.testing.assert_allclose(clipped, (pixels - IMAGENET_MEAN) / IMAGENET_STD, rtol=1e-5, atol=1e-5)
  beyond = np.abs(X) > 2
  assert np.all((pixels[beyond] == 0) | (pixels[beyond] == 1))
  with pytest.raises(ValueError, match='input_map'):
    encoders.imagenet_input(X, tv, 'minmax')


@pytest.mark.slow
def test_imagenet_encoder_from_converted_random_weights(tmp_path):
  model = resnet.make_resnet('resnet50', **convert.MODEL_KWARGS['torchvision'])
  x = np.random.default_rng(0).normal(scale=4.0, size=(3, 32, 32, 3)).astype(np.float32)
  variables = jax.jit(lambda x: model.init(jax.random.key(0, impl='rbg'), x, train=False))(x[:1])
  path = str(tmp_path / 'converted')
  convert.save_converted(path, variables['params'], variables['batch_stats'],
                         convert.metadata_for('torchvision', 'random.pth'))
  encoder = encoders.imagenet(path, image_size=32)
  assert encoder.identity()['input_map'] == 'standardised'
  assert encoder.identity()['converted']['source'] == 'torchvision'
  h, z = encoder.embed(x, 'gelslim', batch_size=2)
  # torchvision weights see the z-scores themselves.
  want = np.asarray(jax.jit(lambda v, x: model.apply(v, x, train=False))(variables, x))
  assert np.abs(want).mean() > 1e-3
  np.testing.assert_allclose(h, want, rtol=1e-4, atol=1e-4 * np.abs(want).mean())
  np.testing.assert_array_equal(h, z)
  clipped = encoders.imagenet(path, image_size=32, input_map='clip')
  assert clipped.identity() != encoder.identity()
  assert not np.allclose(clipped.embed(x, 'gelslim', 2)[0], h, rtol=1e-3)
  assert bn_stats.bn_stats_mode(encoder) == 'shared'
  assert bn_stats.available_modes(encoder) == ('shared', 'recalibrated')
