"""The sensor registry: what each tactile sensor's data is and how it is preprocessed.

A dataset lists its sensors in its metadata (`metadata["sensors"]`, written by
the builders from `metadata_entries`): name, kind, raw frame shape and the
rotation into the common image frame. The input pipeline, the model, the losses
and the evaluators take the list from there (`from_metadata`), so a dataset
with three sensors trains and evaluates on three without other changes.

Each sensor is one of two kinds, and each kind has one preprocessing
(cttp_jax/data/preprocess.py; docs/paper_settings.md §2 for the authors'):
  * 'depth': a float32 (H, W) imprint in metres (reference minus contact
    depth), normalised with one mean/std of the train split, repeated to 3
    channels (the Soft Bubble);
  * 'rgb_difference': a uint8 (H, W, 3) frame and its unpressed reference;
    the signal is (frame - reference) / 255, normalised per channel (the
    GelSlim, the DIGIT).
Both are rotated by `rotate_k` quarter turns (np.rot90 over axes (0, 1)) into
the Soft Bubble's image frame, then resized to the model's square input.

The dataset stores a sensor's frame under its name and its reference under
`<name>_ref`. Adding a sensor means one entry here and one simulator module
(docs/sensors.md).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Sequence

KINDS = ("depth", "rgb_difference")
CHANNELS = {"depth": 1, "rgb_difference": 3}


class SensorError(ValueError):
  """A dataset's sensor list is malformed or names an unknown sensor."""


@dataclasses.dataclass(frozen=True)
class SensorSpec:
  """One sensor: its name (the dataset's feature key), title, kind and mounting, and
  every other fact the library needs about it (tests/repo/test_sensor_names.py keeps
  sensor names out of other modules, so a new sensor is one entry here)."""
  name: str
  title: str
  kind: str
  rotate_k: int  # Quarter turns (np.rot90, axes (0, 1)) into the Bubble's image frame.
  description: str
  short_title: str = ""
  """What prose calls the sensor once introduced ('Bubble' for the Soft Bubble);
  empty: its title."""
  record_fields: tuple[str, ...] = ()
  """The fields of a Touch2Touch `.pt` record (data_prep/touch2touch_layout.py) that
  `cttp-embed` reads: the frame, then its reference for an RGB sensor. Empty: the
  lab recorded no such files of it, so its frames come as .png or .npy."""
  plot_style: tuple[str, str] | None = None
  """(colour, marker) of its points in the t-SNE plots (cttp_jax/evaluation/tsne.py);
  None: the next of tsne.OTHER_STYLES."""
  max_imprint_m: float | None = None
  """A depth sensor's deepest plausible imprint (m): a deeper one given to
  `cttp-embed` is a unit mistake (millimetres) and refused. None: unchecked."""

  def __post_init__(self):
    if self.kind not in KINDS:
      raise SensorError(f"sensor {self.name!r}: kind {self.kind!r} is not one of {KINDS}")
    if self.record_fields and len(self.record_fields) != (1 if self.kind == "depth" else 2):
      raise SensorError(f"sensor {self.name!r}: record_fields {self.record_fields} must be the "
                        "frame alone (depth) or the frame and its reference (RGB)")
    if not self.short_title:
      object.__setattr__(self, "short_title", self.title)  # Frozen: set once, here.

  @property
  def reference_key(self) -> str:
    return f"{self.name}_ref"

  @property
  def channels(self) -> int:
    """Channels of the normalisation statistics: 1 for depth, 3 for RGB."""
    return CHANNELS[self.kind]


REGISTRY = {
    "bubble": SensorSpec(
        "bubble", "Soft Bubble", "depth", 0,
        "Soft Bubble imprint: reference minus contact depth (m).",
        short_title="Bubble", record_fields=("bubble_imprint",),
        plot_style=("#FFCB05", "o"),  # Michigan maize, as the paper's Fig. 5.
        max_imprint_m=0.1),  # The membrane is a few cm deep.
    "gelslim": SensorSpec(
        "gelslim", "GelSlim", "rgb_difference", 2,
        "GelSlim RGB frame, recorded turned 180 degrees relative to the Bubble.",
        record_fields=("gelslim", "gelslim_ref"),
        plot_style=("#00274C", "o")),  # Michigan blue, as the paper's Fig. 5.
    "digit": SensorSpec(
        "digit", "DIGIT", "rgb_difference", 1,
        "DIGIT-like RGB frame (simulated only), mounted in portrait: one counter-clockwise "
        "quarter turn brings it into the Bubble's frame.",
        plot_style=("#D86018", "^")),
}
# Touch2Touch's two sensors, in the order of every table and plot; also what a dataset
# built before sensors were listed in its metadata holds.
TOUCH2TOUCH = ("bubble", "gelslim")
# The simulator's three (synthetic_touch demo3, large3, full3, tiny3).
SIMULATED = tuple(REGISTRY)


def title(name: str) -> str:
  """A sensor's name for tables and plots (the name itself for one not registered)."""
  return REGISTRY[name].title if name in REGISTRY else name


def direction(src: str, dst: str) -> str:
  """A (training or query sensor, test or gallery sensor) pair by initials: 'B->G'."""
  return f"{src[0].upper()}->{dst[0].upper()}"


def pair_label(a: str, b: str) -> str:
  """An unordered pair by initials, for a figure of both sensors alike: 'B-D'."""
  return f"{a[0].upper()}-{b[0].upper()}"


def directions(sensors: Sequence[str]) -> dict[str, list[tuple[str, str]]]:
  """Every ordered pair of `sensors`, as 'within' (a sensor with itself: the diagonal,
  in sensor order) and 'across' (the others, train-major). Two sensors give
  within B->B, G->G and across B->G, G->B, the paper's four directions."""
  labels = [direction(s, s) for s in sensors]
  if len(set(labels)) != len(labels):
    raise SensorError(f"sensors {list(sensors)} share an initial; their directions "
                      f"({', '.join(labels)}) would not tell them apart")
  return {"within": [(s, s) for s in sensors],
          "across": [(s, d) for s in sensors for d in sensors if d != s]}


def direction_labels(sensors: Sequence[str]) -> dict[str, list[str]]:
  """`directions(sensors)` by their labels: {'within': ['B->B', 'G->G'], 'across':
  ['B->G', 'G->B']} for Touch2Touch, the order of the paper's tables."""
  return {kind: [direction(*pair) for pair in pairs]
          for kind, pairs in directions(sensors).items()}


def get(name: str) -> SensorSpec:
  if name not in REGISTRY:
    raise SensorError(f"unknown sensor {name!r}; the registry (data_prep/sensors.py) has "
                      f"{', '.join(REGISTRY)}")
  return REGISTRY[name]


@dataclasses.dataclass(frozen=True)
class DatasetSensor:
  """A sensor as one dataset holds it: its registry entry and raw frame shape."""
  spec: SensorSpec
  shape: tuple[int, int]

  @property
  def name(self) -> str:
    return self.spec.name


def metadata_entries(shapes: Mapping[str, Sequence[int]]) -> list[dict[str, Any]]:
  """metadata["sensors"] for sensors {name: raw (H, W)}, in the given order."""
  out = []
  for name, shape in shapes.items():
    spec = get(name)
    out.append({"name": name, "title": spec.title, "kind": spec.kind,
                "shape": [int(v) for v in shape], "rotate_k": spec.rotate_k})
  return out


def from_metadata(entries: Sequence[Mapping[str, Any]] | None, where: str,
                  legacy_shapes: Mapping[str, Sequence[int]] | None = None
                  ) -> tuple[DatasetSensor, ...]:
  """A dataset's sensors from its metadata["sensors"] (`where` names the dataset).

  Without the entry (datasets built before it existed) the sensors are the two
  legacy ones with `legacy_shapes`. Each entry must agree with the registry:
  the preprocessing is the registry's, so a mismatch would silently change it.
  """
  if entries is None:
    if legacy_shapes is None:
      raise SensorError(f"{where}: metadata has no 'sensors' list")
    return tuple(DatasetSensor(get(n), tuple(int(v) for v in legacy_shapes[n]))
                 for n in TOUCH2TOUCH)
  if not isinstance(entries, (list, tuple)) or not entries:
    raise SensorError(f"{where}: metadata field 'sensors' must be a non-empty list, got "
                      f"{entries!r}")
  out = []
  for i, entry in enumerate(entries):
    if not isinstance(entry, Mapping) or "name" not in entry or "shape" not in entry:
      raise SensorError(f"{where}: metadata 'sensors'[{i}] must have 'name' and 'shape', "
                        f"got {entry!r}")
    try:
      spec = get(entry["name"])
    except SensorError as e:
      raise SensorError(f"{where}: metadata 'sensors'[{i}]: {e}") from None
    for field in ("kind", "rotate_k"):
      if field in entry and entry[field] != getattr(spec, field):
        raise SensorError(
            f"{where}: metadata 'sensors'[{i}] ({spec.name}) has {field} {entry[field]!r}, "
            f"but the registry (data_prep/sensors.py) says {getattr(spec, field)!r}")
    shape = tuple(int(v) for v in entry["shape"])
    if len(shape) != 2 or min(shape) <= 0:
      raise SensorError(f"{where}: metadata 'sensors'[{i}] ({spec.name}) has shape "
                        f"{entry['shape']!r}; expected (height, width)")
    out.append(DatasetSensor(spec, shape))
  names = [s.name for s in out]
  if len(set(names)) != len(names):
    raise SensorError(f"{where}: metadata 'sensors' names a sensor twice: {names}")
  return tuple(out)
