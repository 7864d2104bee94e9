"""The ImageNet baseline's input map, written out here with the published
ImageNet constants (its code path with converted random ResNet-50 weights:
test_encoders_slow.py), and the random-init encoder."""

import numpy as np
import pytest

from cttp_jax.configs import tiny
from cttp_jax.evaluation import encoders
from cttp_jax.models import convert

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


def test_random_init_encoder_is_deterministic_and_named():
  a = encoders.random_init(tiny.get_config(), seed=3)
  b = encoders.random_init(tiny.get_config(), seed=3)
  c = encoders.random_init(tiny.get_config(), seed=4)
  x = np.random.default_rng(0).normal(size=(6, 16, 16, 3)).astype(np.float32)
  np.testing.assert_array_equal(a.embed(x, "bubble", 4)[0], b.embed(x, "bubble", 4)[0])
  assert not np.allclose(a.embed(x, "bubble", 4)[0], c.embed(x, "bubble", 4)[0])
  assert a.identity() == b.identity() != c.identity()
  assert a.identity()["name"] == "resnet_ri"
