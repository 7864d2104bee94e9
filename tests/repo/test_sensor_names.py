"""Sensor facts live in the registry (data_prep/sensors.py): no other module names a sensor.

A sensor's frame-file fields, plot style, titles and limits are fields of its
`SensorSpec`, so adding or changing a sensor means one registry entry. This test
scans the code of the library (cttp_jax) and of data_prep, string literals and
names, for each registered sensor's name, title and short title and for the
direction labels ('B->G'), and fails listing file:line. Comments and docstrings
are prose and may describe the paper's sensors; a config choosing sensors by name
is user input (experiments/, outside the scan).
"""

import ast
import io
import os
import re
import tokenize

from data_prep import sensors as sensors_lib
from tests import paths

ROOT = paths.REPO
SCANNED = ("cttp_jax", "data_prep")
# Where sensor names stay, each with its reason (paths relative to ROOT; a folder ends in /).
EXEMPT = {
    "data_prep/sensors.py": "the registry itself",
    "data_prep/simulator/": "one simulator module per sensor, by design (docs/sensors.md)",
    # The Touch2Touch raw format: its .pt files' fields and folders are the lab's, per
    # sensor, and the simulator that writes them has one config per sensor.
    "data_prep/records.py": "the Touch2Touch .pt format",
    "data_prep/touch2touch_layout.py": "the Touch2Touch raw tree's folders",
    "data_prep/builders/": "the builders of the Touch2Touch format and its simulation",
    "data_prep/synthetic_examples.py": "the simulator's per-sensor captures",
    "data_prep/cli.py": "simulator configs and raw-format record sizes",
    "data_prep/contact_sheet.py": "draws the simulator's two sensors side by side",
    # Checks against the authors' own figures and statistics of their two sensors.
    "data_prep/validation/": "compares with the authors' figures of their two sensors",
    "data_prep/norm_stats.py": "the authors' published statistics, by their keys",
}


def _patterns(registry=None) -> list[re.Pattern]:
  """Each registered name (as a word of a key or identifier: 'bubble', 'train_bubble'),
  title and short title, and every direction label among the registered sensors."""
  specs = list((registry or sensors_lib.REGISTRY).values())
  out = [re.compile(rf"(?<![a-z]){re.escape(s.name)}(?![a-z])") for s in specs]
  out += [re.compile(rf"(?<![A-Za-z]){re.escape(t)}(?![a-z])")
          for t in dict.fromkeys(t for s in specs for t in (s.title, s.short_title))]
  labels = sensors_lib.direction_labels([s.name for s in specs])
  out += [re.compile(rf"(?<![A-Za-z]){re.escape(d)}(?![A-Za-z])")
          for kind in labels.values() for d in kind]
  return out


def _prose(tree: ast.AST) -> set[tuple[int, int]]:
  """Where the docstrings are: every string standing alone as a statement."""
  return {(node.lineno, node.col_offset) for node in ast.walk(tree)
          if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
          and isinstance(node.value.value, str)}


def sensor_names(source: str, patterns) -> list[tuple[int, str]]:
  """(line, token) of each string literal or name of `source` naming a sensor."""
  prose = _prose(ast.parse(source))
  found = []
  for token in tokenize.generate_tokens(io.StringIO(source).readline):
    if token.type == tokenize.STRING and token.start in prose:
      continue
    if token.type in (tokenize.STRING, tokenize.NAME) and any(
        p.search(token.string) for p in patterns):
      found.append((token.start[0], token.string))
  return found


def _scanned_files():
  for top in SCANNED:
    for folder, dirs, files in os.walk(os.path.join(ROOT, top)):
      dirs[:] = sorted(d for d in dirs if not d.startswith((".", "__")))
      for name in sorted(files):
        rel = os.path.relpath(os.path.join(folder, name), ROOT).replace(os.sep, "/")
        if name.endswith(".py") and not any(
            rel == e or (e.endswith("/") and rel.startswith(e)) for e in EXEMPT):
          yield rel


def test_finds_a_planted_sensor_name():
  source = ('"""Docstrings may name the GelSlim."""\n'
            '# So may comments: the Soft Bubble.\n'
            'def f(train_bubble):\n'
            '  """The Bubble\'s."""\n'
            '  return {"gelslim": 1, "isdigit": 2}["B->G"]\n')
  found = sensor_names(source, _patterns())
  assert found == [(3, "train_bubble"), (5, '"gelslim"'), (5, '"B->G"')], found


def test_every_exemption_is_there():
  missing = [e for e in EXEMPT if not os.path.exists(os.path.join(ROOT, e))]
  assert not missing, f"exempt paths that no longer exist (drop them): {missing}"


def test_no_module_outside_the_registry_names_a_sensor():
  patterns = _patterns()
  hits = [f"{rel}:{line}: {text[:80]}" for rel in _scanned_files()
          for line, text in sensor_names(open(os.path.join(ROOT, rel)).read(), patterns)]
  assert not hits, ("sensor names outside the registry (data_prep/sensors.py); read the fact "
                    "from the sensor's SensorSpec instead:\n" + "\n".join(hits))
