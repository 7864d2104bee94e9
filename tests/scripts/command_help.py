"""The --help text of console commands, all in this one process (by
tests/repo/test_readme_commands.py).

  python tests/scripts/command_help.py LINES.json OUT.json

LINES.json: a list of command lines, each a list of tokens [command, arg, ...].
For each it follows the command's subcommands as far as the line's leading words
name them (`cttp-data build synthetic ...` -> the help of `cttp-data build
synthetic`) and writes to OUT.json a list of {'path': the command and
subcommands, 'help': that help text, 'error': why there is none, or null}. Each
command is its console entry point (pyproject.toml's [project.scripts]) called with
`--help` as its argv, as the installed script would run it; one process keeps the
imports (JAX, TFDS) to one start-up.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import io
import json
import re
import sys

_CHOICES = re.compile(r"^\s*\{([\w,-]+)\}")


def subcommands(help_text: str) -> list[str]:
  """The subcommand names a help lists under 'positional arguments' ({a,b,...})."""
  lines = help_text.splitlines()
  if "positional arguments:" not in lines:
    return []
  for line in lines[lines.index("positional arguments:") + 1:]:
    if not line.strip():
      break
    found = _CHOICES.match(line)
    if found:
      return found.group(1).split(",")
  return []


def entry_point(command: str):
  found = importlib.metadata.entry_points(group="console_scripts", name=command)
  return next(iter(found)).load() if found else None


def help_of(path: list[str]) -> tuple[str | None, str | None]:
  """(help text, None) of `path` (a command and its subcommands), or (None, why not)."""
  fn = entry_point(path[0])
  if fn is None:
    return None, f"{path[0]}: no such console command (pyproject.toml [project.scripts])"
  out = io.StringIO()
  argv = sys.argv
  sys.argv = [*path, "--help"]
  try:
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()) as err:
      try:
        fn()
      except SystemExit as e:
        if e.code not in (0, None):
          return None, f"{' '.join(path)} --help: exit status {e.code}: {err.getvalue()[-500:]}"
  finally:
    sys.argv = argv
  return out.getvalue(), None


def main() -> None:
  with open(sys.argv[1]) as f:
    lines = json.load(f)
  cache: dict[tuple[str, ...], tuple[str | None, str | None]] = {}
  results = []
  for tokens in lines:
    path = [tokens[0]]
    while True:
      key = tuple(path)
      if key not in cache:
        cache[key] = help_of(path)
      text, error = cache[key]
      following = tokens[len(path)] if len(tokens) > len(path) else None
      names = subcommands(text or "")
      if text is None or not names or following is None or following not in names:
        if text is not None and names and following not in names:
          error = (f"{' '.join(path)}: {following!r} is not one of its subcommands "
                   f"({', '.join(names)})")
          text = None
        break
      path.append(following)
    results.append({"path": path, "help": text, "error": error})
  with open(sys.argv[2], "w") as f:
    json.dump(results, f)


if __name__ == "__main__":
  main()
