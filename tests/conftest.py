"""Shared fixtures: one tiny simulated dataset built per test session.

The test process gets the XLA CPU defaults the console commands set at start
(cttp_jax/runtime.py), here before any test imports jax, so tests run the
same numerics and speed as the commands.
"""

from __future__ import annotations

import os

import pytest

from cttp_jax import runtime

runtime.set_xla_defaults()


def _build(config: str, tmp_path_factory) -> str:
  from data_prep.builders.synthetic_touch import synthetic_touch_dataset_builder as b
  from cttp_jax.data import dataset as dataset_lib
  from cttp_jax.data import stats as stats_lib
  data_dir = str(tmp_path_factory.mktemp("tfds"))
  builder = b.Builder(config=config, data_dir=data_dir, num_workers=min(2, os.cpu_count() or 1))
  builder.download_and_prepare()
  ds = dataset_lib.open_dataset(str(builder.data_path))
  stats_lib.load_or_compute_stats(ds)
  return ds.directory


@pytest.fixture(scope="session")
def tiny_dataset_dir(tmp_path_factory) -> str:
  """The `tiny` synthetic dataset, built once through our own (no-TF) path."""
  return _build("tiny", tmp_path_factory)


@pytest.fixture(scope="session")
def tiny3_dataset_dir(tmp_path_factory) -> str:
  """`tiny3`: the tiny dataset's grasps and images plus the simulated DIGIT."""
  return _build("tiny3", tmp_path_factory)


@pytest.fixture(scope="session")
def tiny_tools_dataset_dir(tmp_path_factory) -> str:
  """`tiny_tools`: the tiny dataset's splits bit for bit, plus the pretraining-only tools'
  split extra_tools_train."""
  return _build("tiny_tools", tmp_path_factory)


@pytest.fixture(scope="session")
def tiny_trained_run(tiny_dataset_dir, tmp_path_factory) -> str:
  """A 2-step `tiny` run on the tiny dataset (for the export and embedding tests)."""
  from cttp_jax.configs import tiny
  from cttp_jax.training import cttp
  workdir = str(tmp_path_factory.mktemp("tiny_run"))
  config = tiny.get_config("num_examples=32")
  config.data.dir = tiny_dataset_dir
  cttp.train(config, workdir)
  return workdir
