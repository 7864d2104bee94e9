"""Raw sensor frames -> model inputs, checked, with the training preprocessing.

    images = frames.prepare("gelslim", frames, reference, description)   # [N, S, S, 3]

`description` is preprocess.describe()'s record of a run (its statistics and
the frame shapes it was trained on). Frames are what the sensors produce:
  gelslim, digit (RGB sensors): frames [N, H, W, 3] (or one [H, W, 3]), uint8
           or floats holding whole numbers 0..255, and `reference`, the
           unpressed frame: one [H, W, 3] for all or one per frame.
  bubble:  the imprint [N, H, W] in metres (reference=None), or depth frames
           with their reference depth (imprint = reference - depth).
Each frame then goes through preprocess.preprocess_sensor, the very function
the training pipeline maps over the dataset.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from cttp_jax.data import preprocess as preprocess_lib


class FrameError(ValueError):
  """Frames of the wrong shape, dtype or range; the message names the argument."""


def _numeric(name: str, x: Any) -> np.ndarray:
  if hasattr(x, "detach") and hasattr(x, "cpu"):  # A torch tensor, without importing torch.
    x = x.detach().cpu().numpy()
  x = np.asarray(x)
  if not (np.issubdtype(x.dtype, np.integer) or np.issubdtype(x.dtype, np.floating)):
    raise FrameError(f"{name}: dtype {x.dtype} is not a number type")
  if np.issubdtype(x.dtype, np.floating) and not np.all(np.isfinite(x)):
    raise FrameError(f"{name}: {int(np.size(x) - np.isfinite(x).sum())} NaN/inf value(s)")
  return x


def _batched(name: str, x: np.ndarray, frame_shape: tuple[int, ...], what: str) -> np.ndarray:
  """x as [N, *frame_shape]; a single frame becomes N = 1."""
  if x.shape == frame_shape:
    return x[None]
  if x.ndim == len(frame_shape) + 1 and x.shape[1:] == frame_shape and len(x):
    return x
  hint = ""
  if len(frame_shape) == 3 and x.ndim >= 3 and x.shape[-3] == 3 and \
      np.moveaxis(x, -3, -1).shape[-3:] == tuple(frame_shape):  # Only where it would fit.
    hint = " (channels first? move the channel axis last: np.moveaxis(x, -3, -1))"
  raise FrameError(f"{name}: shape {tuple(x.shape)}, expected {what} [N, {', '.join(map(str, frame_shape))}] "
                   f"or one frame {frame_shape}, the frames the run was trained on{hint}")


def _pixels(name: str, x: np.ndarray) -> np.ndarray:
  """GelSlim frames hold 8-bit values, as the dataset builders require."""
  if x.min() < 0 or x.max() > 255:
    raise FrameError(f"{name}: values outside 0..255 ([{x.min()}, {x.max()}]); expected 8-bit "
                     "RGB pixel values")
  if np.issubdtype(x.dtype, np.floating) and np.any(x != np.round(x)):
    scaled = " (scaled to 0..1? multiply by 255)" if x.max() <= 1 else ""
    raise FrameError(f"{name}: non-integer values; expected whole numbers 0..255{scaled}")
  return x


def _described_sensor(sensor: str, description: Mapping[str, Any]):
  described = {s.name: s for s in preprocess_lib.described_sensors(description)}
  if sensor not in described:
    raise FrameError(f"sensor: {sensor!r} is not one of the run's sensors {tuple(described)}")
  return described[sensor]


def prepare(sensor: str, frames: Any, reference: Any, description: Mapping[str, Any]
            ) -> np.ndarray:
  """Model inputs [N, S, S, 3] float32 for raw frames of `sensor`."""
  described = _described_sensor(sensor, description)
  spec, shape = described.spec, tuple(described.shape)
  norm = preprocess_lib.normalisation_of(description)
  size = int(description["image_size"])
  frames = _numeric("frames", frames)
  if spec.kind == "rgb_difference":
    frames = _pixels("frames", _batched("frames", frames, shape + (3,), "RGB frames"))
    if reference is None:
      raise FrameError(f"reference: {spec.title} frames need their unpressed reference frame "
                       f"{shape + (3,)}; the model sees (frame - reference) / 255")
    reference = _pixels("reference", _batched("reference", _numeric("reference", reference),
                                              shape + (3,), "reference frames"))
    _check_pairing(frames, reference)
    refs = np.broadcast_to(reference, frames.shape)
    return np.stack([preprocess_lib.preprocess_sensor(spec, f, r, size, norm)
                     for f, r in zip(frames, refs)])
  what = "depth frames (metres)" if reference is not None else "imprints (metres)"
  frames = _batched("frames", frames, shape, what)
  if reference is not None:
    reference = _batched("reference", _numeric("reference", reference), shape, "reference depths")
    _check_pairing(frames, reference)
    frames = reference.astype(np.float32) - frames.astype(np.float32)  # The imprint.
  deepest = float(np.abs(frames).max())
  if spec.max_imprint_m is not None and deepest > spec.max_imprint_m:
    raise FrameError(f"frames: an imprint of {deepest:g} m; expected metres (a touch presses a "
                     "few mm, e.g. 0.005). Millimetres? Divide by 1000")
  return np.stack([preprocess_lib.preprocess_sensor(spec, f, None, size, norm) for f in frames])


def _check_pairing(frames: np.ndarray, reference: np.ndarray) -> None:
  if len(reference) not in (1, len(frames)):
    raise FrameError(f"reference: {len(reference)} reference frames for {len(frames)} frames; "
                     "give one for all or one per frame")
