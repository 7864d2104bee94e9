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


def test_parse_arg_takes_a_bare_value_for_a_sole_parameter():
  assert loader.parse_arg("tiny", preset="demo").preset == "tiny"
  assert loader.parse_arg(None, preset="demo").preset == "demo"
  with pytest.raises(loader.ConfigError, match="expected key=value"):
    loader.parse_arg("tiny", preset="demo", seed=1)  # Two parameters: no guessing.
  with pytest.raises(loader.ConfigError, match="expected key=value"):
    loader.parse_arg("256", batch_size=64)  # Only a string parameter takes a bare value.


def test_training_config_arguments_equal_setting_the_fields_by_hand():
  by_hand = loader.load_config(loader.config_path("demo"))
  by_hand.train.global_batch_size = 256
  assert loader.load_config(loader.config_path("demo") + ":batch_size=256") == by_hand
  seeded = loader.load_config(loader.config_path("paper"))
  seeded.seed = 7
  assert loader.load_config(loader.config_path("paper") + ":seed=7") == seeded
  for name in ("demo", "tiny", "paper"):  # No argument: exactly the config file's fields.
    assert loader.load_config(loader.config_path(name) + ":") == loader.load_config(
        loader.config_path(name))


def test_num_examples_sets_the_length_and_the_rhythm():
  """What the batch-size sweep did by hand before: 11,880 pairs at batch 256 is 46 steps,
  logged every 46 // 20 = 2 steps and checkpointed every max(10, 46 // 4) = 11."""
  c = loader.load_config(loader.config_path("demo") + ":batch_size=256,seed=43,num_examples=11880")
  want = loader.load_config(loader.config_path("demo"))
  want.seed = 43
  want.train.global_batch_size = 256
  want.train.num_epochs = 0
  want.train.num_examples = 11880
  want.train.log_every_steps = 2
  want.train.checkpoint_every_steps = 11
  assert c == want
  small = loader.load_config(loader.config_path("tiny") + ":batch_size=32,num_examples=594")
  assert (small.train.num_examples, small.train.log_every_steps,
          small.train.checkpoint_every_steps) == (594, 1, 10)  # 18 steps.
  with pytest.raises(loader.ConfigError, match="'epochs' is not known; known: batch_size, "
                     "num_examples, seed"):
    loader.load_config(loader.config_path("demo") + ":epochs=3")


def test_experiment_presets_are_config_files():
  from experiments import common  # pylint: disable=g-import-not-at-top
  sweep = common.load_preset("sweep", "tiny", "test")
  assert (sweep.dataset, sweep.train_config, sweep.batch_sizes, sweep.seeds, sweep.epochs) == (
      "tiny", "tiny", (16, 32), (42,), 1.0)
  demo = common.load_preset("sweep", "preset=demo", "test")
  # The demo keeps 32, 128 and 256, with three seeds (the protocol's minimum).
  assert demo.batch_sizes == (32, 128, 256) and demo.seeds == (42, 43, 44) and demo.epochs == 10.0
  paper = common.load_preset("sweep", "paper", "test")
  assert paper.batch_sizes == (16, 32, 64, 128, 256) and len(paper.seeds) >= 3
  assert common.load_preset("baselines", "tiny", "test").t3 == "size=tiny,image_size=16"
  baselines = common.load_preset("baselines", "paper", "test")
  assert (baselines.dataset, baselines.train_config, baselines.t3) == ("full", "paper", "size=paper")
  with pytest.raises(SystemExit, match="test: error: Unknown preset 'huge'; choose one of demo"):
    common.load_preset("baselines", "huge", "test")
