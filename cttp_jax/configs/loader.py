"""Config files as data: `path/to/config.py[:arg]` plus `a.b=value` overrides.

Every run of the project (CTTP, T3, sweep and baseline presets) is an
ml_collections ConfigDict returned by a config file's `get_config(arg)`, as in
big_vision. `arg` is a comma-separated list of `key=value` pairs that the file
reads with `parse_arg` (for example `cttp_jax/configs/demo.py:batch_size=256`);
overrides then set single fields (`train.num_epochs=50`). Both parse values by
the type of the field they replace, so `"256"` becomes an int where the
default is an int.
"""

from __future__ import annotations

import ast
import difflib
import importlib.util
import inspect
import os
from typing import Any, Callable, Mapping, Sequence

import ml_collections


class ConfigError(ValueError):
  """A config file, argument or override that cannot be used; says which."""


# Fields that say one thing two ways: an override setting one of them (to anything but 0)
# sets the others to 0, so `--config.train.num_examples=N` alone changes a run's length
# whatever the config file set (docs/decisions.md, session 8).
ALTERNATIVES = (("train.num_epochs", "train.num_examples"),)
# The config files of the T3 baseline (cttp-t3-train); the others are CTTP's (cttp-train).
T3_PRESETS = ("t3",)


def type_name(value: Any) -> str:
  """'an int', 'a float', 'a str' ...: the article and name of `value`'s type."""
  name = type(value).__name__
  return f"{'an' if name[0] in 'aeiou' else 'a'} {name}"


def _parse_value(text: str, like: Any, where: str) -> Any:
  """`text` as a value of the type of `like` (the default it replaces)."""
  if isinstance(like, bool):
    lowered = text.strip().lower()
    if lowered in ("true", "1", "yes"):
      return True
    if lowered in ("false", "0", "no"):
      return False
    raise ConfigError(f"{where}: expected true or false, got {text!r}")
  if isinstance(like, str) or like is None and not text:
    return text
  try:
    value = ast.literal_eval(text)
  except (ValueError, SyntaxError):
    if like is None:
      return text
    raise ConfigError(f"{where}: expected {type_name(like)}, got {text!r}") from None
  if isinstance(like, (tuple, list)) and not isinstance(value, (tuple, list)):
    value = (value,)
  if isinstance(like, tuple):
    value = tuple(value)
  if isinstance(like, float) and isinstance(value, int) and not isinstance(value, bool):
    value = float(value)
  if like is not None and not isinstance(value, type(like)):
    raise ConfigError(f"{where}: expected {type_name(like)}, got {text!r}")
  return value


def parse_arg(arg: str | Mapping[str, Any] | None, **defaults) -> ml_collections.ConfigDict:
  """`"batch_size=256,seed=43"` (the command line's form) or `{"batch_size": 256}`
  (between Python functions) -> ConfigDict over `defaults`, typed like them.

  A sole string parameter also takes a bare value (big_vision's convenience):
  `parse_arg("tiny", preset="demo")` is `parse_arg("preset=tiny", preset="demo")`.
  An unknown key is an error that lists the known ones.
  """
  out = ml_collections.ConfigDict(dict(defaults))
  if isinstance(arg, Mapping):
    for key, value in arg.items():
      if key not in defaults:
        raise ConfigError(f"config argument {key!r} is not known; known: {', '.join(sorted(defaults))}")
      if isinstance(value, str) and not isinstance(defaults[key], str):
        value = _parse_value(value, defaults[key], f"config argument {key!r}")
      elif defaults[key] is not None and not isinstance(value, type(defaults[key])) and not (
          isinstance(defaults[key], float) and isinstance(value, int)):
        raise ConfigError(f"config argument {key!r}: expected "
                          f"{type_name(defaults[key])}, got {value!r}")
      out[key] = float(value) if isinstance(defaults[key], float) else value
    return out
  if arg and len(defaults) == 1 and "=" not in arg and "," not in arg:
    (name, default), = defaults.items()
    if isinstance(default, str):
      arg = f"{name}={arg}"
  for item in (arg or "").split(","):
    if not item.strip():
      continue
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep:
      raise ConfigError(f"config argument {item!r}: expected key=value")
    if key not in defaults:
      raise ConfigError(f"config argument {key!r} is not known; known: {', '.join(sorted(defaults))}")
    out[key] = _parse_value(text.strip(), defaults[key], f"config argument {key!r}")
  return out


def _import_file(path: str):
  if not os.path.isfile(path):
    name = os.path.basename(path)[:-3] if path.endswith(".py") else None
    own = (f"; this package's own {name}.py is --config {name}"
           if name and name in presets() else "")
    raise ConfigError(f"config file {path!r} does not exist{own}")
  name = "cttp_config_" + os.path.splitext(os.path.basename(path))[0]
  spec = importlib.util.spec_from_file_location(name, path)
  module = importlib.util.module_from_spec(spec)
  try:
    spec.loader.exec_module(module)
  except SyntaxError as e:  # The file's own mistake, said in one line (where and what).
    where = f"{e.filename or path}, line {e.lineno}" if e.lineno else (e.filename or path)
    raise ConfigError(f"config file {path!r} is not valid Python: {where}: {e.msg}"
                      + (f": {e.text.strip()!r}" if e.text and e.text.strip() else "")) from None
  if not hasattr(module, "get_config"):
    raise ConfigError(f"config file {path!r} has no get_config()")
  return module


def override(config: ml_collections.ConfigDict, assignment: str) -> None:
  """Applies `a.b=value` to config in place, typed like the field it replaces."""
  key, sep, text = assignment.partition("=")
  if not sep:
    raise ConfigError(f"config override {assignment!r}: expected field=value")
  *parents, leaf = key.strip().split(".")
  node = config
  for i, part in enumerate(parents):
    if part not in node or not isinstance(node[part], (ml_collections.ConfigDict, dict)):
      raise ConfigError(f"config override {key!r}: no field {'.'.join(parents[:i + 1])!r}")
    node = node[part]
  if leaf not in node:
    known = ", ".join(sorted(node.keys()))
    raise ConfigError(f"config override {key!r}: no field {leaf!r} here; known: {known}")
  where = f"config field {key.strip()!r}"
  if text.strip() == "None" and node[leaf] is not None and not isinstance(node[leaf], str):
    raise ConfigError(f"{where}: expected {type_name(node[leaf])}, got 'None'"
                      + _unset_hint(key.strip()))
  value = _parse_value(text, node[leaf], where)
  with config.unlocked():
    node[leaf] = value
    if value:
      for other in _alternatives(key.strip()):
        _set_if_present(config, other, 0)


def _alternatives(key: str) -> list[str]:
  return [k for group in ALTERNATIVES if key in group for k in group if k != key]


def _unset_hint(key: str) -> str:
  others = _alternatives(key)
  if not others:
    return ""
  return (f"; 0 leaves it unset, and setting {' or '.join(f'--config.{o}=N' for o in others)} "
          "alone is enough (it sets this one to 0)")


def _set_if_present(config: ml_collections.ConfigDict, key: str, value: Any) -> None:
  *parents, leaf = key.split(".")
  node = config
  for part in parents:
    if part not in node:
      return
    node = node[part]
  if leaf in node:
    node[leaf] = value


# In a known-fields mapping (check_known_fields): a field whose contents are not checked.
OPEN = "<any fields>"


def _dotted(known: Mapping, prefix: str = "") -> list[str]:
  out = []
  for key, value in known.items():
    out.append(prefix + key)
    if isinstance(value, Mapping):
      out += _dotted(value, f"{prefix}{key}.")
  return out


def check_known_fields(config: ml_collections.ConfigDict, known: Mapping, source: str) -> None:
  """Raises ConfigError naming the first field of `config` that `known` lacks (a nested
  mapping of every field a config of its kind may have; OPEN where any goes): a field
  misspelt in a config file, which ml_collections would otherwise add silently. The
  message names the nearest known field (difflib) or lists the section's."""
  def walk(node, ref: Mapping, prefix: str) -> None:
    for key in node.keys():
      if key not in ref:
        raise ConfigError(_unknown_field(prefix + key, ref, prefix, known, source))
      if isinstance(ref[key], Mapping) and hasattr(node[key], "keys"):
        walk(node[key], ref[key], f"{prefix}{key}.")
  walk(config, known, "")


def _unknown_field(key: str, ref: Mapping, prefix: str, known: Mapping, source: str) -> str:
  leaf = key[len(prefix):]
  # The same name in another section first (model.temperature: loss.temperature), then
  # the nearest name here, then the nearest anywhere.
  near = [d for d in _dotted(known) if d.rsplit(".", 1)[-1] == leaf]
  near = near or [prefix + k for k in difflib.get_close_matches(leaf, list(ref), n=1, cutoff=0.6)]
  near = near or difflib.get_close_matches(key, _dotted(known), n=1, cutoff=0.75)
  text = f"config file {source!r} sets config.{key}, which is not a known field"
  if near:
    return f"{text}; did you mean config.{near[0]}?"
  section = f"config.{prefix[:-1]}" if prefix else "config"
  return f"{text}; the fields of {section} are {', '.join(sorted(ref))}"


def as_mapping(arg: str) -> dict[str, str]:
  """'a=1,b=x' -> {'a': '1', 'b': 'x'} (values parsed later, by parse_arg)."""
  out = {}
  for item in arg.split(","):
    if item.strip():
      key, sep, text = item.partition("=")
      if not sep:
        raise ConfigError(f"config argument {item!r}: expected key=value")
      out[key.strip()] = text.strip()
  return out


def resolve_path(path: str) -> str:
  """A config file's path, or the name of one of this package's (`tiny`, `demo`, ...)."""
  if os.path.isfile(path) or os.sep in path or path.endswith(".py"):
    return path
  return config_path(path)


def load_config(spec: str, overrides: Sequence[str] = (),
                args: Mapping[str, Any] | None = None,
                check: Callable[[ml_collections.ConfigDict, str], None] | None = None
                ) -> ml_collections.ConfigDict:
  """`path.py[:arg]` (or a preset name, `demo[:arg]`) -> its get_config(arg), with
  `field=value` overrides applied. `args` (Python values) join the spec's arg: the
  file's get_config then gets one mapping. `check(config, path)` sees the file's
  config before the overrides (e.g. check_known_fields: a command's known fields)."""
  path, _, arg = spec.partition(":")
  module = _import_file(resolve_path(path))
  if args:
    arg = {**(as_mapping(arg) if arg else {}), **args}
  if arg and not inspect.signature(module.get_config).parameters:
    raise ConfigError(f"config file {path!r} takes no argument, got {arg!r}")
  config = module.get_config(arg) if arg else module.get_config()
  if check is not None:
    check(config, path)
  for assignment in overrides:
    override(config, assignment)
  return config


def presets(kind: str | None = None) -> dict[str, str]:
  """{name: the first sentence of its docstring} of this package's config files (cttp-train
  --help lists them; `--config NAME` finds them). `kind`: 'cttp' (cttp-train's) or 't3'
  (cttp-t3-train's, T3_PRESETS) only; None: all."""
  import ast  # pylint: disable=g-import-not-at-top,reimported
  here = os.path.dirname(__file__)
  out = {}
  for file in sorted(os.listdir(here)):
    if file.endswith(".py") and not file.startswith("_") and file not in ("loader.py", "common.py"):
      name = file[:-3]
      if kind is not None and (name in T3_PRESETS) != (kind == "t3"):
        continue
      with open(os.path.join(here, file)) as f:
        doc = ast.get_docstring(ast.parse(f.read())) or ""
      out[name] = first_sentence(doc)
  return out


def first_sentence(doc: str) -> str:
  """The first sentence of a docstring's first paragraph, its lines joined."""
  paragraph = " ".join(doc.split("\n\n", 1)[0].split())
  for i, char in enumerate(paragraph):
    if char == "." and (i + 1 == len(paragraph) or paragraph[i + 1] == " " and
                        paragraph[i + 2:i + 3].isupper()):
      return paragraph[:i + 1]
  return paragraph


def config_path(name: str) -> str:
  """The path of one of this package's config files, by name (`demo`, `paper`, ...)."""
  path = os.path.join(os.path.dirname(__file__), f"{name}.py")
  if not os.path.isfile(path):
    known = sorted(f[:-3] for f in os.listdir(os.path.dirname(__file__))
                   if f.endswith(".py") and not f.startswith("_") and f not in ("loader.py", "common.py"))
    raise ConfigError(f"no config named {name!r} in cttp_jax/configs; known: {', '.join(known)}")
  return path
