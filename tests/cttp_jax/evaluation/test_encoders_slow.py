"""The ImageNet baseline's code path with converted random ResNet-50 weights (the slow tier)."""

import jax
import numpy as np
import pytest

from cttp_jax.evaluation import bn_stats, encoders
from cttp_jax.models import convert, resnet

pytestmark = pytest.mark.slow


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
