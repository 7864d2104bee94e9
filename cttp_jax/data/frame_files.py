"""Reading raw sensor frames from files for `cttp-embed`.

  * `.pt`: a Touch2Touch record (data_prep/touch2touch_layout.py) holding the
    sensor's `SensorSpec.record_fields`: a GelSlim file `gelslim` and
    `gelslim_ref` [2, 3, H, W], a Bubble file `bubble_imprint` [2, 1, H, W];
    each gives one row per finger (`<file>#right`, `<file>#left`). A file of
    another sensor is passed over, so a whole raw tree can be the input.
  * `.png`: one RGB frame (8-bit; the GelSlim's or the DIGIT's); the
    reference comes from --reference.
  * `.npy`: one frame or a stack [N, ...] (`<file>#<i>`): RGB frames with
    --reference; Bubble imprints, or depth frames with a --reference depth.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Iterator

import numpy as np

from data_prep import records
from data_prep import sensors as sensors_lib
from data_prep import touch2touch_layout as layout

SUFFIXES = (".pt", ".png", ".npy")


class FrameFileError(ValueError):
  """A file that cannot be read as frames; the message names it."""


class OtherSensor(Exception):
  """A .pt record of another sensor (not an error: the input may be a whole tree)."""


@dataclasses.dataclass(frozen=True)
class Frames:
  names: list[str]  # One per frame: the file, and '#finger' or '#index' where it holds several.
  frames: np.ndarray
  reference: np.ndarray | None


def list_inputs(path: str) -> list[str]:
  """The frame files at `path` (a file, or a folder searched recursively), sorted."""
  if os.path.isfile(path):
    if not path.endswith(SUFFIXES):
      raise FrameFileError(f"{path}: not a frame file; expected one of {SUFFIXES}")
    return [path]
  if not os.path.isdir(path):
    raise FileNotFoundError(f"--input {path}: no such file or folder")
  found = []
  for root, dirs, files in os.walk(path):
    dirs[:] = sorted(d for d in dirs if not d.startswith("."))
    found += [os.path.join(root, f) for f in sorted(files)
              if f.endswith(SUFFIXES) and not f.startswith(".")]
  if not found:
    raise FrameFileError(f"--input {path}: no {', '.join(SUFFIXES)} files under it")
  return found


def read_image(path: str) -> np.ndarray:
  """An 8-bit RGB PNG -> [H, W, 3] uint8."""
  import cv2  # pylint: disable=g-import-not-at-top
  image = cv2.imread(path, cv2.IMREAD_UNCHANGED)
  if image is None:
    raise FrameFileError(f"{path}: not a readable image")
  if image.dtype != np.uint8 or image.ndim != 3 or image.shape[-1] not in (3, 4):
    raise FrameFileError(f"{path}: a {image.dtype} image of shape {image.shape}; expected an "
                         "8-bit RGB frame")
  return np.ascontiguousarray(image[..., 2::-1])  # BGR(A) -> RGB


def read_array(path: str) -> np.ndarray:
  if path.endswith(".png"):
    return read_image(path)
  try:
    return np.load(path, allow_pickle=False)
  except (OSError, ValueError) as e:
    raise FrameFileError(f"{path}: not a readable .npy array ({e})") from e


def _recorded() -> list[sensors_lib.SensorSpec]:
  """The sensors Touch2Touch .pt records hold, in registry order."""
  return [spec for spec in sensors_lib.REGISTRY.values() if spec.record_fields]


def _read_pt(path: str, sensor: str) -> Frames:
  spec = sensors_lib.get(sensor)
  fields = spec.record_fields
  if not fields:
    held = " and ".join(f"the {s.short_title}" for s in _recorded())
    raise FrameFileError(f"{path}: Touch2Touch .pt records hold {held}, "
                         f"not the {sensor}; give its frames as .png or .npy")
  record = layout.load_record(path)  # PairError (a RecordError) names the file.
  if not isinstance(record, dict) or not all(k in record for k in fields):
    if isinstance(record, dict) and any(all(k in record for k in s.record_fields)
                                        for s in _recorded() if s.name != sensor):
      raise OtherSensor(path)
    raise FrameFileError(f"{path}: a {sensor} record needs field(s) {', '.join(fields)}")
  first = records._as_numpy(record[fields[0]])  # pylint: disable=protected-access
  shape = (len(records.FINGER_NAMES),) + tuple(first.shape[1:])
  checked = records.validate_record(record, {k: shape for k in fields}, path)
  names = [f"{path}#{finger}" for finger in records.FINGER_NAMES]
  if spec.kind == "rgb_difference":  # [2, 3, H, W] frame and reference, channels last.
    frame, reference = (np.moveaxis(checked[k], 1, -1) for k in fields)
    return Frames(names, frame, reference)
  return Frames(names, checked[fields[0]][:, 0], None)  # [2, 1, H, W]: the imprint.


def read(path: str, sensor: str, reference: np.ndarray | None) -> Frames:
  """The frames of one file. Raises OtherSensor for another sensor's .pt,
  FrameFileError / records.RecordError for an unusable file."""
  if path.endswith(".pt"):
    return _read_pt(path, sensor)
  rgb = sensors_lib.get(sensor).kind == "rgb_difference"
  if not rgb and path.endswith(".png"):
    rgb_titles = ", ".join(s.title for s in sensors_lib.REGISTRY.values()
                           if s.kind == "rgb_difference")
    raise FrameFileError(f"{path}: PNG holds RGB frames ({rgb_titles}); give {sensor} "
                         "imprints (metres) as .npy or .pt")
  array = read_array(path)
  single = array.ndim == (3 if rgb else 2)
  names = [path] if single else [f"{path}#{i}" for i in range(len(array))]
  return Frames(names, array, reference)


def iter_frames(paths: list[str], sensor: str, reference: np.ndarray | None
                ) -> Iterator[tuple[str, Frames | None, Exception | None]]:
  """(path, frames or None, error or None) for each file; another sensor's
  .pt files give (path, None, None)."""
  for path in paths:
    try:
      yield path, read(path, sensor, reference), None
    except OtherSensor:
      yield path, None, None
    except (FrameFileError, records.RecordError) as e:
      yield path, None, e
