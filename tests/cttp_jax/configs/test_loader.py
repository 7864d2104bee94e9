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
  with pytest.raises(loader.ConfigError, match="expected an int, got 'abc'"):
    loader.parse_arg("batch_size=abc", batch_size=64)
  with pytest.raises(loader.ConfigError, match="expected a float, got 'x'"):
    loader.parse_arg("lr=x", lr=0.1)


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


def test_a_syntax_error_in_a_config_file_is_a_config_error_naming_the_line(tmp_path):
  path = tmp_path / "broken.py"
  path.write_text("def get_config():\n  c = dict(a=1\n  return c\n")
  with pytest.raises(loader.ConfigError) as error:
    loader.load_config(str(path))
  message = str(error.value)
  assert message.startswith(f"config file {str(path)!r} is not valid Python: {path}, line ")
  assert "\n" not in message  # One line.


def test_a_missing_copy_of_a_package_config_names_the_preset(tmp_path, monkeypatch):
  """`--config cttp_jax/configs/tiny.py` outside the repository: the file is not there,
  but the package's own is `--config tiny`."""
  monkeypatch.chdir(tmp_path)
  with pytest.raises(loader.ConfigError, match=r"'cttp_jax/configs/tiny.py' does not exist; "
                     r"this package's own tiny.py is --config tiny$"):
    loader.load_config("cttp_jax/configs/tiny.py")
  with pytest.raises(loader.ConfigError, match=r"'elsewhere/mine.py' does not exist$"):
    loader.load_config("elsewhere/mine.py")


def _known_check(config, source):
  from cttp_jax.configs import common  # pylint: disable=g-import-not-at-top
  loader.check_known_fields(config, common.known_fields(), source)


@pytest.mark.parametrize("line,message", [
    ("c.loss.temprature = 0.1", "sets config.loss.temprature, which is not a known field; "
                                "did you mean config.loss.temperature?"),
    ("c.model.temperature = 0.1", "did you mean config.loss.temperature?"),
    ("c.model.encoder.widht = 8", "did you mean config.model.encoder.width?"),
    ("c.trian = {'num_epochs': 3}", "did you mean config.train?"),
    ("c.model.zzz = 1", "the fields of config.model are bn_mode, bn_running, dtype, "),
])
def test_a_misspelt_field_in_a_config_file_names_the_nearest_known_one(tmp_path, line, message):
  path = tmp_path / "typo.py"
  path.write_text("from cttp_jax.configs import tiny\n\n\ndef get_config():\n"
                  f"  c = tiny.get_config()\n  {line}\n  return c\n")
  with pytest.raises(loader.ConfigError, match=f"config file {str(path)!r} ") as error:
    loader.load_config(str(path), check=_known_check)
  assert message in str(error.value)


def test_every_preset_has_known_fields_only():
  """The known fields (configs/common.py) hold every field the presets set; the encoder's
  are ResNet's."""
  import dataclasses  # pylint: disable=g-import-not-at-top
  from cttp_jax.configs import common  # pylint: disable=g-import-not-at-top
  from cttp_jax.configs import t3  # pylint: disable=g-import-not-at-top
  from cttp_jax.evaluation import registry  # pylint: disable=g-import-not-at-top
  from cttp_jax.models import resnet  # pylint: disable=g-import-not-at-top
  for name in loader.presets("cttp"):
    loader.load_config(name, check=_known_check)
  for arg in ("size=tiny", "size=demo,mode=class", "size=paper,mode=pose"):
    loader.check_known_fields(loader.load_config(f"t3:{arg}"), t3.known_fields(), "t3")
  fields = {f.name for f in dataclasses.fields(resnet.ResNet)} - {"parent", "name", "dtype"}
  assert set(common.ENCODER_FIELDS) == fields | {"name"}
  evals = common.known_fields()["evals"]
  assert set(evals) == set(registry.EVALUATORS)
  for name, settings in evals.items():
    assert set(settings) == set(registry.EVALUATORS[name].FIELDS), name


def test_setting_one_length_field_unsets_the_other():
  """A run's length is train.num_epochs or train.num_examples: an override of one sets the
  other to 0, so either works whatever the config file set."""
  demo = loader.load_config("demo", ["train.num_examples=64000"])  # Demo sets epochs.
  assert (demo.train.num_epochs, demo.train.num_examples) == (0, 64000)
  tiny = loader.load_config("tiny", ["train.num_epochs=3"])  # Tiny sets examples.
  assert (tiny.train.num_epochs, tiny.train.num_examples) == (3, 0)
  assert loader.load_config("demo", ["train.num_examples=0"]).train.num_epochs == (
      loader.load_config("demo").train.num_epochs)  # 0 unsets nothing else.
  with pytest.raises(loader.ConfigError, match=r"config field 'train.num_epochs': expected an "
                     r"int, got 'None'; 0 leaves it unset, and setting "
                     r"--config.train.num_examples=N alone is enough"):
    loader.load_config("demo", ["train.num_epochs=None"])


def test_presets_are_described_by_their_first_whole_sentence():
  described = loader.presets()
  assert described["reference_authors"].endswith("MMintLab/CTTP training.py).")
  assert described["reference_pose_grouped"] == (
      "Reference with pose-grouped negatives at temperature 0.1: the identity study's best "
      "label-free setting across sensors.")
  assert "t3" not in loader.presets("cttp") and list(loader.presets("t3")) == ["t3"]
  assert loader.first_sentence("One e.g. two. Three.\n\nMore.") == "One e.g. two."
