"""The library's house: no circle, no arrow back up.

Its modules import each other without a cycle, lazily or not, and only
downwards through LAYERS: the files and the process, what a run is made of,
the run directory, the step, what reads runs, the trainers, the commands.
Read from the source (ast), so a function-level import counts as an edge too:
a lazy import is still a cycle (or an arrow back up) a reader has to untangle.
`experiments` and the tests are not the library's to import.
"""

import ast
import os

import pytest

from tests import paths

ROOT = paths.REPO
PACKAGE = "cttp_jax"


def _modules():
  out = {}
  for folder, _, files in os.walk(os.path.join(ROOT, PACKAGE)):
    for name in files:
      if name.endswith(".py"):
        path = os.path.join(folder, name)
        rel = os.path.relpath(path, ROOT)[:-3].split(os.sep)
        if rel[-1] == "__init__":
          rel = rel[:-1]
        out[".".join(rel)] = path
  return out


def _imports(path, modules):
  """The package modules a file imports (`from a import b` counts `a.b` if a module)."""
  found = set()
  for node in ast.walk(ast.parse(open(path).read(), path)):
    if isinstance(node, ast.Import):
      names = [alias.name for alias in node.names]
    elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
      names = [f"{node.module}.{alias.name}" for alias in node.names] + [node.module]
    else:
      continue
    for name in names:
      while name and name not in modules:
        name = name.rpartition(".")[0]
      if name and name != PACKAGE:
        found.add(name)
  return found


def _graph():
  modules = _modules()
  return {m: _imports(p, modules) - {m} for m, p in modules.items()}


def _cycle(graph):
  """One import cycle as a list of modules, or None (depth-first search)."""
  state, stack = {}, []

  def visit(node):
    state[node] = "open"
    stack.append(node)
    for nxt in sorted(graph.get(node, ())):
      if state.get(nxt) == "open":
        return stack[stack.index(nxt):] + [nxt]
      if nxt not in state:
        found = visit(nxt)
        if found:
          return found
    state[node] = "done"
    stack.pop()
    return None

  for node in sorted(graph):
    if node not in state:
      found = visit(node)
      if found:
        return found
  return None


def test_finds_a_planted_cycle():
  assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
  assert _cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_the_library_has_no_import_cycle():
  graph = _graph()
  assert ("cttp_jax.training.cttp" in graph
          and "cttp_jax.training.state" in graph["cttp_jax.inference"])
  cycle = _cycle(graph)
  assert cycle is None, "import cycle: " + " -> ".join(cycle)


# The library's floors, lowest first: a module imports its own floor or those below
# (a module's floor is that of the longest name here it starts with). The packages
# training and rundir are on the ground floor: their __init__ is a docstring only.
LAYERS = (
    ("files and the process", ("cttp_jax.timing", "cttp_jax.runtime", "cttp_jax.rundir.io_util",
                               "cttp_jax.rundir.provenance", "cttp_jax.rundir.config_io",
                               "cttp_jax.rundir.metrics_writer", "cttp_jax.rundir.workdir_lock",
                               "cttp_jax.rundir", "cttp_jax.training")),
    ("what a run is made of", ("cttp_jax.losses", "cttp_jax.data", "cttp_jax.models",
                               "cttp_jax.configs")),
    ("the run directory's checkpoints and record", ("cttp_jax.rundir.checkpointing",
                                                    "cttp_jax.rundir.run_record")),
    ("the step", ("cttp_jax.training.state", "cttp_jax.training.gradcache",
                  "cttp_jax.training.sharding", "cttp_jax.training.nan_guard",
                  "cttp_jax.training.step")),
    ("what reads runs", ("cttp_jax.inference", "cttp_jax.evaluation")),
    ("the trainers", ("cttp_jax.training.loop", "cttp_jax.training.config_checks",
                      "cttp_jax.training.learning_curves", "cttp_jax.training.cttp",
                      "cttp_jax.training.seeds", "cttp_jax.training.t3")),
    ("the commands", ("cttp_jax.cli",)),
)
# The arrows back up there are, each with its reason.
UPWARD = {
    # A preset's log / checkpoint rhythm follows its step count, which only
    # config_checks.total_steps derives (one place); imported lazily, at the call.
    ("cttp_jax.configs.common", "cttp_jax.training.config_checks"),
}


def _layer(module):
  prefixes = [(name, i) for i, (_, names) in enumerate(LAYERS) for name in names
              if module == name or module.startswith(name + ".")]
  return max(prefixes, key=lambda p: len(p[0]))[1] if prefixes else None


def test_every_module_has_a_floor():
  assert [m for m in _graph() if m != PACKAGE and _layer(m) is None] == []
  for package in ("cttp_jax.training", "cttp_jax.rundir"):  # Docstrings only.
    assert _graph()[package] == set(), package


def test_no_module_imports_a_floor_above_its_own():
  graph = _graph()
  up = {(a, b) for a, deps in graph.items() for b in deps
        if a != PACKAGE and _layer(b) > _layer(a)}
  assert up - UPWARD == set(), "\n".join(
      f"{a} ({LAYERS[_layer(a)][0]}) imports {b} ({LAYERS[_layer(b)][0]})"
      for a, b in sorted(up - UPWARD))
  assert UPWARD <= up, f"no longer imported upwards (drop from UPWARD): {UPWARD - up}"


def _reachable(graph, start):
  seen, todo = set(), [start]
  while todo:
    for nxt in graph.get(todo.pop(), ()):
      if nxt not in seen:
        seen.add(nxt)
        todo.append(nxt)
  return seen


def test_the_step_does_not_import_the_loop():
  graph = _graph()
  for step in ("cttp_jax.training.step", "cttp_jax.training.state", "cttp_jax.inference"):
    reached = _reachable(graph, step)
    assert not reached & {"cttp_jax.training.loop", "cttp_jax.training.cttp",
                          "cttp_jax.training.seeds", "cttp_jax.training.t3"}, (step, reached)


def test_the_run_directory_imports_no_trainer_or_reader():
  for module, deps in _graph().items():
    if module.startswith("cttp_jax.rundir"):
      assert not [d for d in deps if d.startswith(("cttp_jax.training", "cttp_jax.evaluation",
                                                   "cttp_jax.inference", "cttp_jax.cli"))], module


@pytest.mark.parametrize("package", ["cttp_jax", "cttp_jax/training", "cttp_jax/rundir"])
def test_a_package_docstring_names_what_lives_in_it(package):
  """A newcomer finds the file for the loss, the step, the loop or the checkpoints
  from the docstrings, without a search: each names every module beside it."""
  folder = os.path.join(ROOT, package)
  doc = ast.get_docstring(ast.parse(open(os.path.join(folder, "__init__.py")).read())) or ""
  entries = sorted(n for n in os.listdir(folder) if not n.startswith(("_", "."))
                   and (n.endswith(".py") or os.path.isdir(os.path.join(folder, n, ""))
                        and os.path.exists(os.path.join(folder, n, "__init__.py"))))
  missing = [n for n in entries if (n if n.endswith(".py") else n + "/") not in doc]
  assert not missing, f"{package}/__init__.py's docstring does not name {missing}"


@pytest.mark.parametrize("outside", ["experiments", "benchmarks", "tests", "notebooks"])
def test_the_library_imports_nothing_outside_it(outside):
  modules = _modules()
  for module, path in modules.items():
    for node in ast.walk(ast.parse(open(path).read(), path)):
      names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
               [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
      assert not any(n == outside or n.startswith(outside + ".") for n in names), (module, names)


def test_the_raw_frame_reader_does_not_import_the_simulator():
  import subprocess  # pylint: disable=g-import-not-at-top
  import sys  # pylint: disable=g-import-not-at-top
  code = ("import sys; import cttp_jax.data.frame_files, cttp_jax.cli.embed; "
          "print(sorted(m for m in sys.modules if m.startswith('data_prep.simulator')))")
  out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
  assert out.stdout.strip() == "[]", out.stdout
