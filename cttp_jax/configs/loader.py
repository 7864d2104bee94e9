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
import importlib.util
import inspect
import os
from typing import Any, Mapping, Sequence

import ml_collections


class ConfigError(ValueError):
  """A config file, argument or override that cannot be used; says which."""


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
    raise ConfigError(f"{where}: expected a {type(like).__name__}, got {text!r}") from None
  if isinstance(like, (tuple, list)) and not isinstance(value, (tuple, list)):
    value = (value,)
  if isinstance(like, tuple):
    value = tuple(value)
  if isinstance(like, float) and isinstance(value, int) and not isinstance(value, bool):
    value = float(value)
  if like is not None and not isinstance(value, type(like)):
    raise ConfigError(f"{where}: expected a {type(like).__name__}, got {text!r}")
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
        raise ConfigError(f"config argument {key!r}: expected a "
                          f"{type(defaults[key]).__name__}, got {value!r}")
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
    raise ConfigError(f"config file {path!r} does not exist")
  name = "cttp_config_" + os.path.splitext(os.path.basename(path))[0]
  spec = importlib.util.spec_from_file_location(name, path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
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
  value = _parse_value(text, node[leaf], f"config field {key.strip()!r}")
  with config.unlocked():
    node[leaf] = value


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
                args: Mapping[str, Any] | None = None) -> ml_collections.ConfigDict:
  """`path.py[:arg]` (or a preset name, `demo[:arg]`) -> its get_config(arg), with
  `field=value` overrides applied. `args` (Python values) join the spec's arg: the
  file's get_config then gets one mapping."""
  path, _, arg = spec.partition(":")
  module = _import_file(resolve_path(path))
  if args:
    arg = {**(as_mapping(arg) if arg else {}), **args}
  if arg and not inspect.signature(module.get_config).parameters:
    raise ConfigError(f"config file {path!r} takes no argument, got {arg!r}")
  config = module.get_config(arg) if arg else module.get_config()
  for assignment in overrides:
    override(config, assignment)
  return config


def presets() -> dict[str, str]:
  """{name: the first line of its docstring} of this package's config files (cttp-train
  --help lists them; `--config NAME` finds them)."""
  import ast  # pylint: disable=g-import-not-at-top,reimported
  here = os.path.dirname(__file__)
  out = {}
  for file in sorted(os.listdir(here)):
    if file.endswith(".py") and not file.startswith("_") and file not in ("loader.py", "common.py"):
      with open(os.path.join(here, file)) as f:
        doc = ast.get_docstring(ast.parse(f.read())) or ""
      out[file[:-3]] = doc.splitlines()[0] if doc else ""
  return out


def config_path(name: str) -> str:
  """The path of one of this package's config files, by name (`demo`, `paper`, ...)."""
  path = os.path.join(os.path.dirname(__file__), f"{name}.py")
  if not os.path.isfile(path):
    known = sorted(f[:-3] for f in os.listdir(os.path.dirname(__file__))
                   if f.endswith(".py") and not f.startswith("_") and f not in ("loader.py", "common.py"))
    raise ConfigError(f"no config named {name!r} in cttp_jax/configs; known: {', '.join(known)}")
  return path
