"""The T3 trainer's config errors (a run on the shared loop, its checkpoints, metrics, pose
statistics, eval hook and backbone, and kill-and-resume: test_t3_slow.py)."""

from __future__ import annotations

import pytest

from cttp_jax.configs import t3 as t3_configs
from cttp_jax.training import t3

CONFIG_ARG = "size=tiny,image_size=16"


def _config(data_dir, mode, **train_fields):
  config = t3_configs.get_config(f"{CONFIG_ARG},mode={mode}")
  config.data.dir = data_dir
  config.train.update(train_fields)
  return config


def test_config_errors(tiny_dataset_dir, tmp_path):
  with pytest.raises(ValueError, match="--data-dir"):
    t3.train(_config("", "mae"), str(tmp_path))
  config = _config(tiny_dataset_dir, "class")
  config.pretraining.num_classes = 5
  with pytest.raises(ValueError, match="12 tools.*num_classes=12"):
    t3.train(config, str(tmp_path))
  with pytest.raises(ValueError, match="num_steps must be positive"):
    t3.train(_config(tiny_dataset_dir, "mae", num_steps=0), str(tmp_path))
