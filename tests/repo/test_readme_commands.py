"""The command lines of the README (and docs/using_outside.md) work as written.

Fast: every command line of their fenced command blocks is checked against the code.
Each `cttp-*` command is a console script and takes every flag the line gives it
(its --help, all read in one process: tests/scripts/command_help.py), with a value
it accepts: a `{a,b}` choice, a simulator preset (cttp-data --config), a config
that loads (cttp-train / cttp-t3-train --config SPEC, with its --config.a.b=value
overrides), an experiment preset that loads (--preset); every path into the
repository exists; every extra a `pip install` names is in pyproject.toml; the
pytest lines' flags are pytest's. The lines that take seconds as written run here
(RUN_AS_WRITTEN). Slow (test_readme_commands_slow.py): README's "Step by step" run in
order at tiny scale (the demo data and configs replaced by the tiny ones, a few steps each).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import tomllib

from tests import paths


REPO = paths.REPO
DOCS = ("README.md", os.path.join("docs", "using_outside.md"))
HELP_SCRIPT = os.path.join(paths.SCRIPTS, "command_help.py")
# Paths into the repository that a line may name: they must exist.
REPO_DIRS = ("cttp_jax/", "data_prep/", "experiments/", "notebooks/", "docs/", "benchmarks/",
             "tests/")
# The experiment commands' --preset: experiments/<study>/config.py:<preset> must load.
EXPERIMENT_CONFIGS = {"cttp-sweep": "sweep", "cttp-baselines": "baselines",
                      "cttp-scaling": "scaling", "cttp-ablation": "negatives_ablation",
                      "cttp-sensors": "sensor_count", "cttp-identity": "identity"}
SIMULATOR_CONFIG_COMMANDS = (("cttp-data", "simulate"), ("cttp-data", "show"),
                             ("cttp-data", "simulate-raw"), ("cttp-data", "build", "synthetic"))
CONFIG_SPEC_COMMANDS = ("cttp-train", "cttp-t3-train")
# Shell words that are not commands to check.
SHELL = ("python3 -m venv", ".", "source", "cd", "export", "rm", "ls", "mkdir")
# README lines that take seconds as written: run here, in a temporary directory.
RUN_AS_WRITTEN = ("cttp-data simulate --config full", "cttp-data show --config full --out sheet.png")


def _blocks(text: str, doc: str) -> list[str]:
  """The fenced blocks of commands: README's bash blocks; elsewhere, the blocks whose
  every line is a shell command line (starts with `cttp-` or is a continuation)."""
  out = []
  for lang, body in re.findall(r"^```(\w*)\n(.*?)^```", text, flags=re.M | re.S):
    if lang == "bash" or (lang == "" and doc != "README.md" and all(
        line.startswith(("cttp-", " ")) or not line.strip() for line in body.splitlines())):
      out.append(body)
  return out


def command_lines(doc: str) -> list[str]:
  """The command lines of `doc`, continuations joined (a trailing backslash, or an
  indented synopsis line such as `    [--step N] ...`)."""
  with open(os.path.join(REPO, doc)) as f:
    text = f.read()
  lines: list[str] = []
  for body in _blocks(text, doc):
    joining = False
    for raw in body.splitlines():
      if not raw.strip():
        joining = False
        continue
      if lines and (joining or raw.startswith(" ")):
        lines[-1] += " " + raw.strip()
      else:
        lines.append(raw.strip())
      joining = lines[-1].endswith("\\")
      lines[-1] = lines[-1].rstrip("\\").rstrip()
  return lines


def segments(line: str) -> list[list[str]]:
  """The simple commands of a line (split at &&, ||, ;, |), comments and leading
  VAR=value assignments left out, synopsis brackets [ ] dropped."""
  tokens = []
  for token in shlex.split(line, comments=True):
    token = token.lstrip("[") if token.startswith("[-") else token
    token = token.rstrip("]") if "[" not in token else token
    if token:
      tokens.append(token)
  out, current = [], []
  for token in tokens + ["&&"]:
    if token in ("&&", "||", ";", "|"):
      while current and re.fullmatch(r"[A-Za-z_]\w*=.*", current[0]):
        current.pop(0)
      if current:
        out.append(current)
      current = []
    else:
      current.append(token)
  return out


def _all_commands() -> list[tuple[str, list[str]]]:
  return [(f"{doc}: {line}", seg) for doc in DOCS for line in command_lines(doc)
          for seg in segments(line)]


def _options(help_text: str) -> set[str]:
  """The flags a help lists as its options (argparse: an entry starts 2 spaces in)."""
  found = set()
  for line in help_text.splitlines():
    entry = re.match(r"^  (-\S.*)$", line)
    if entry:
      found.update(re.findall(r"(?<![\w-])(--?[A-Za-z][\w-]*)", entry.group(1).split("  ")[0]))
  return found


def _flag_values(tokens: list[str]):
  """(flag, value or None) of the tokens, `--flag=value` and `--flag value` alike."""
  for i, token in enumerate(tokens):
    if token.startswith("-") and len(token) > 1:
      if "=" in token:
        flag, value = token.split("=", 1)
      else:
        following = tokens[i + 1] if i + 1 < len(tokens) else None
        flag, value = token, (following if following and not following.startswith("-")
                              else None)
      yield flag, value


def _pyproject() -> dict:
  with open(os.path.join(REPO, "pyproject.toml"), "rb") as f:
    return tomllib.load(f)


def _is_placeholder(value: str) -> bool:
  return bool(re.fullmatch(r"[A-Z][A-Z0-9_]*", value))


def _check_paths(where: str, tokens: list[str], problems: list[str]) -> None:
  for token in tokens:
    value = (token.split("=", 1)[-1] if token.startswith("-") else token).split(":", 1)[0]
    if value.startswith(REPO_DIRS) and not os.path.exists(os.path.join(REPO, value)):
      problems.append(f"{where}: {value} does not exist in the repository")


def _check_cttp(where: str, tokens: list[str], found: dict, problems: list[str]) -> None:
  """Flags and values of one cttp-* command against its help (found) and its code."""
  from cttp_jax.configs import loader  # pylint: disable=g-import-not-at-top
  from data_prep.simulator import presets  # pylint: disable=g-import-not-at-top
  if found["error"]:
    problems.append(f"{where}: {found['error']}")
    return
  path, text = tuple(found["path"]), found["help"]
  options = _options(text)
  args = tokens[len(path):]
  overrides = []
  for flag, value in _flag_values(args):
    if path[0] in CONFIG_SPEC_COMMANDS and flag.startswith("--config."):
      overrides.append(f"{flag[len('--config.'):]}={value}")
      continue
    if flag not in options:
      problems.append(f"{where}: {' '.join(path)} has no option {flag} (its --help lists "
                      f"{', '.join(sorted(options))})")
      continue
    if value is None or _is_placeholder(value):
      continue
    choices = re.search(rf"{re.escape(flag)} \{{([^}}]+)\}}", text)
    if choices and value not in choices.group(1).split(","):
      problems.append(f"{where}: {flag} {value}: not one of {{{choices.group(1)}}}")
    if flag == "--config" and path in SIMULATOR_CONFIG_COMMANDS and value not in presets.PRESETS:
      problems.append(f"{where}: --config {value}: no simulator preset of that name "
                      f"({', '.join(presets.PRESETS)})")
    if flag == "--preset":
      if path[0] not in EXPERIMENT_CONFIGS:
        problems.append(f"{where}: {path[0]} --preset: add the command's experiment config "
                        "to EXPERIMENT_CONFIGS")
        continue
      config = os.path.join(REPO, "experiments", EXPERIMENT_CONFIGS[path[0]], "config.py")
      try:
        loader.load_config(f"{config}:{value}")
      except Exception as e:  # pylint: disable=broad-except
        problems.append(f"{where}: --preset {value}: {e}")
  if path[0] in CONFIG_SPEC_COMMANDS:
    specs = [v for f, v in _flag_values(args) if f == "--config" and v]
    for spec in specs:
      if _is_placeholder(spec):
        continue
      try:
        loader.load_config(spec, overrides)
      except Exception as e:  # pylint: disable=broad-except
        problems.append(f"{where}: --config {spec}: {e}")


def _script(tokens: list[str]) -> list[str]:
  """The command line with its console script resolved beside this Python when there."""
  beside = os.path.join(os.path.dirname(sys.executable), tokens[0])
  return [beside if os.path.exists(beside) else tokens[0], *tokens[1:]]


def _start_helps(commands, tmp_path):
  lines = tmp_path / "lines.json"
  lines.write_text(json.dumps([tokens for _, tokens in commands]))
  out = tmp_path / "helps.json"
  proc = subprocess.Popen([sys.executable, HELP_SCRIPT, str(lines), str(out)], cwd=REPO,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
  return proc, out


def test_the_docs_have_command_lines():
  """The parser finds the lines (so the checks below are not vacuous)."""
  lines = command_lines("README.md")
  assert "cttp-data build synthetic --config demo --data-dir data" in [
      line.split("#")[0].strip() for line in lines]
  assert any(line.startswith("cttp-export --run RUN --format safetensors") and "--bn-stats" in line
             for line in command_lines(DOCS[1]))
  assert segments('A=1 B=2 cmd --x "a b" # note && not') == [["cmd", "--x", "a b"]]
  assert segments(". .venv/bin/activate && pip install -e \".[dev]\"") == [
      [".", ".venv/bin/activate"], ["pip", "install", "-e", ".[dev]"]]
  assert segments("cttp-export --out E [--step N] [--bn-stats a|b [--data-dir DIR]]") == [
      ["cttp-export", "--out", "E", "--step", "N", "--bn-stats", "a|b", "--data-dir", "DIR"]]


def test_every_command_line_names_real_commands_flags_and_values(tmp_path, monkeypatch):
  """Fails if a doc names a command, subcommand, flag, preset, config, extra or repository
  path that does not exist; the lines of RUN_AS_WRITTEN run (seconds each)."""
  monkeypatch.chdir(REPO)  # The lines' config paths are relative to the repository.
  commands = _all_commands()
  cttp = [(w, t) for w, t in commands if t[0].startswith("cttp-")]
  helps, helps_out = _start_helps(cttp, tmp_path)
  pytest_help = subprocess.Popen([sys.executable, "-m", "pytest", "--help"], cwd=REPO,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
  readme = [line.split(" #")[0].strip() for line in command_lines("README.md")]
  runs = {}
  for line in RUN_AS_WRITTEN:
    assert line in readme, f"RUN_AS_WRITTEN names {line!r}, which README.md no longer has"
    runs[line] = subprocess.Popen(_script(shlex.split(line)), cwd=tmp_path, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True)
  project = _pyproject()
  extras = project["project"]["optional-dependencies"]
  scripts = project["project"]["scripts"]
  problems: list[str] = []
  for where, tokens in commands:
    _check_paths(where, tokens, problems)
    head = " ".join(tokens[:3])
    if tokens[0].startswith("cttp-"):
      if tokens[0] not in scripts:
        problems.append(f"{where}: {tokens[0]} is not a console script of pyproject.toml")
    elif tokens[:2] == ["pip", "install"]:
      for token in tokens[2:]:
        named = re.fullmatch(r"\.\[([\w,-]+)\]", token)
        for extra in (named.group(1).split(",") if named else []):
          if extra not in extras:
            problems.append(f"{where}: pyproject.toml has no extra {extra!r}")
    elif tokens[0] == "jupyter":
      if not any(re.match(r"jupyter\b", d) for d in extras.get("notebooks", [])):
        problems.append(f"{where}: the `notebooks` extra does not bring jupyter")
    elif tokens[:3] in (["python", "-m", "pytest"], ["python3", "-m", "pytest"]):
      pass  # Below, against pytest's help.
    elif not any(" ".join(tokens).startswith(s + " ") or tokens == [s] for s in SHELL):
      problems.append(f"{where}: {head}: not a command this test knows; add a check for it")
  out, _ = helps.communicate(timeout=300)
  assert helps.returncode == 0, out[-3000:]
  with open(helps_out) as f:
    found = json.load(f)
  for (where, tokens), result in zip(cttp, found):
    if tokens[0] in scripts:
      _check_cttp(where, tokens, result, problems)
  pytest_text, _ = pytest_help.communicate(timeout=120)
  for where, tokens in commands:
    if tokens[1:3] == ["-m", "pytest"]:
      for flag, _ in _flag_values(tokens[3:]):
        if not re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", pytest_text):
          problems.append(f"{where}: pytest has no option {flag}")
  for line, proc in runs.items():
    out, _ = proc.communicate(timeout=300)
    if proc.returncode:
      problems.append(f"README.md: {line}: exit status {proc.returncode}: {out[-1500:]}")
  assert not problems, "\n".join(problems)
  assert os.path.getsize(tmp_path / "sheet.png") > 0


def test_a_misnamed_command_or_flag_is_caught(tmp_path, monkeypatch):
  """The check itself: a subcommand, a flag, a preset and a config that do not exist."""
  monkeypatch.chdir(REPO)
  bad = [["cttp-data", "bulid", "synthetic"], ["cttp-train", "--config", "tiny", "--work-dir", "r"],
         ["cttp-data", "build", "synthetic", "--config", "demo4"],
         ["cttp-train", "--config", "cttp_jax/configs/nope.py", "--workdir", "r"],
         ["cttp-export", "--run", "RUN", "--format", "onnx", "--out", "e.onnx"]]
  helps, helps_out = _start_helps([("x", t) for t in bad], tmp_path)
  helps.communicate(timeout=300)
  with open(helps_out) as f:
    found = json.load(f)
  for tokens, result in zip(bad, found):
    problems: list[str] = []
    _check_cttp(" ".join(tokens), tokens, result, problems)
    assert problems, tokens


# ---- slow: the Step by step at tiny scale ----
