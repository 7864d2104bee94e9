"""Config files with arguments and overrides (cttp_jax/configs/loader.py)."""

import pytest

from cttp_jax.configs import loader


def test_parse_arg_types_values_like_their_defaults():
  a = loader.parse_arg("batch_size=256,lr=1,name=x,flag=false,sizes=16", batch_size=64, lr=3e-4,
                       name="demo", flag=True, sizes=(16, 32))
  assert a.batch_size == 256 and isinstance(a.batch_size, int)
  assert a.lr == 1.0 and isinstance(a.lr, float)
  assert a.name == "x" and a.flag is False and a.sizes == (16,)


def test_parse_arg_rejects_unknown_and_malformed():
  with pytest.raises(loader.ConfigError, match="'bogus' is not known; known: batch_size"):
    loader.parse_arg("bogus=1", batch_size=64)
  with pytest.raises(loader.ConfigError, match="expected key=value"):
    loader.parse_arg("batch_size", batch_size=64)
  with pytest.raises(loader.ConfigError, match="expected a int, got 'abc'"):
    loader.parse_arg("batch_size=abc", batch_size=64)


def test_load_config_with_overrides():
  c = loader.load_config(loader.config_path("demo"),
                         ["train.num_epochs=3", "loss.temperature=0.1", "model.share_encoder=false"])
  assert c.train.num_epochs == 3 and c.loss.temperature == 0.1 and c.model.share_encoder is False


def test_override_errors_name_the_field():
  c = loader.load_config(loader.config_path("tiny"))
  with pytest.raises(loader.ConfigError, match="'train.bogus'.*no field 'bogus'"):
    loader.override(c, "train.bogus=1")
  with pytest.raises(loader.ConfigError, match="'loss.temperature'"):
    loader.override(c, "loss.temperature=warm")
  with pytest.raises(loader.ConfigError, match="does not exist"):
    loader.load_config("no/such/config.py")
  with pytest.raises(loader.ConfigError, match="no config named 'nope'"):
    loader.config_path("nope")


def test_argument_to_a_config_without_one(tmp_path):
  path = tmp_path / "plain.py"
  path.write_text("import ml_collections\ndef get_config():\n  return ml_collections.ConfigDict({'a': 1})\n")
  assert loader.load_config(str(path)).a == 1
  with pytest.raises(loader.ConfigError, match="takes no argument, got 'a=2'"):
    loader.load_config(f"{path}:a=2")
