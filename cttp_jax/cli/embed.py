r"""cttp-embed: embed raw sensor frames with a trained run or an export.

  cttp-embed --run RUN --sensor gelslim --input RAW_DIR --out embeddings.npz
  cttp-embed --run encoder.pt --sensor gelslim --input frames/ --reference ref.png --out e.npz
  cttp-embed --run RUN --sensor bubble --input imprints.npy --out e.npz [--skip-bad]

--input is a file or a folder (searched recursively) of Touch2Touch `.pt`
records, PNG frames or `.npy` arrays (cttp_jax/data/frame_files.py). Frames
get the run's training preprocessing (cttp_jax/data/frames.py). The .npz
holds `h` [N, D], `z` [N, d], `names` (the file of each row, with #finger or
#index), `sensor`, `identity` (the run's identity, JSON) and `skipped` (JSON
list of {file, reason}). A file that cannot be used stops the command, naming
it, unless --skip-bad.
"""

from __future__ import annotations

import json
import sys

import numpy as np

from cttp_jax import runtime
from cttp_jax.cli import common
from cttp_jax.rundir import io_util
from data_prep import sensors as sensors_lib

PROG = "cttp-embed"


class BadFile(ValueError):
  """A frame file that cannot be embedded (without --skip-bad)."""


def _fix_hint(error: str) -> str:
  """What to do about a file that cannot be embedded: a missing reference is fixed by
  --reference (--skip-bad would skip every such file), anything else per file."""
  if ": reference:" in error or error.startswith("reference:"):
    return ("give the unpressed reference frame with --reference FILE (one frame for all, "
            "or one per frame)")
  return "fix the file or pass --skip-bad to leave it out"


def embed_files(encoder, paths, sensor: str, reference, batch_size: int, skip_bad: bool) -> dict:
  """{"h", "z", "names", "skipped", "other_sensor"} for the frame files `paths`."""
  from tqdm import tqdm  # pylint: disable=g-import-not-at-top
  from cttp_jax.data import frame_files  # pylint: disable=g-import-not-at-top
  from cttp_jax.data import frames as frames_lib  # pylint: disable=g-import-not-at-top
  out = {"h": [], "z": [], "names": [], "skipped": [], "other_sensor": 0}
  pending, pending_names = [], []
  # A record without a sensor list (version 1) is of the two Touch2Touch sensors.
  trained = encoder.preprocessing.get("sensors", sensors_lib.TOUCH2TOUCH)
  if sensor not in trained:  # The run's fault, not a file's: said once, before any file.
    raise ValueError(f"--sensor {sensor}: the run was trained on {', '.join(trained)}; "
                     "embed one of those, or use a run trained with this sensor")

  def flush():
    if pending:
      h, z = encoder.encoder.embed(np.concatenate(pending), sensor, batch_size=batch_size)
      out["h"].append(h)
      out["z"].append(z)
      out["names"] += pending_names
      pending.clear()
      pending_names.clear()

  for path, found, error in tqdm(frame_files.iter_frames(paths, sensor, reference),
                                 total=len(paths), desc=PROG, unit=" files", file=sys.stderr):
    if found is None and error is None:
      out["other_sensor"] += 1
      continue
    if error is None:
      try:
        pending.append(frames_lib.prepare(sensor, found.frames, found.reference,
                                          encoder.preprocessing))
        pending_names.extend(found.names)
      except frames_lib.FrameError as e:
        error = BadFile(f"{path}: {e}")
    if error is not None:
      if not skip_bad:
        raise BadFile(f"{error}\nNothing was written; {_fix_hint(str(error))}")
      out["skipped"].append({"file": path, "reason": str(error)})
    elif sum(map(len, pending)) >= batch_size:
      flush()
  flush()
  for key in ("h", "z"):
    out[key] = np.concatenate(out[key]) if out[key] else np.zeros((0, 0), np.float32)
  return out


def write_npz(path: str, result: dict, sensor: str, identity: dict) -> None:
  """The embeddings file, written to a temporary file and renamed."""
  def write(tmp):
    with open(tmp, "wb") as f:
      np.savez(f, h=result["h"], z=result["z"],
               names=np.asarray(result["names"]), sensor=np.asarray(sensor),
               identity=np.asarray(json.dumps(identity, sort_keys=True)),
               skipped=np.asarray(json.dumps(result["skipped"])))

  io_util.write_atomic(path, write)


def _reference_help() -> str:
  """--reference's help, naming the registry's sensors of each kind."""
  of_kind = lambda kind: " / ".join(s.short_title for s in sensors_lib.REGISTRY.values()
                                    if s.kind == kind)
  return (f"reference frame for PNG/.npy input: the unpressed {of_kind('rgb_difference')} "
          f"frame, or the {of_kind('depth')}'s reference depth (then --input is depth)")


def main(argv=None) -> dict:
  """Embeds the frames; returns embed_files' result."""
  parser = common.ArgumentParser(PROG, __doc__)
  parser.add_argument("--run", required=True, help="a cttp-train run directory or a cttp-export file")
  parser.add_argument("--sensor", required=True, choices=tuple(sensors_lib.REGISTRY),
                      help="one of the run's sensors (data_prep/sensors.py)")
  parser.add_argument("--input", required=True, help="a frame file or a folder of them")
  parser.add_argument("--out", required=True, help="the .npz to write")
  parser.add_argument("--reference", help=_reference_help())
  parser.add_argument("--step", type=int, help="checkpoint step of a run (default: the latest)")
  parser.add_argument("--batch-size", type=int, default=64)
  parser.add_argument("--skip-bad", action="store_true",
                      help="leave unusable files out (listed in the .npz's `skipped`)")
  args = parser.parse_args(argv)
  from cttp_jax import inference  # pylint: disable=g-import-not-at-top
  from cttp_jax.data import frame_files  # pylint: disable=g-import-not-at-top
  if args.batch_size <= 0:
    common.fail(PROG, f"--batch-size: expected a positive integer, got {args.batch_size}")
  with common.exit_on_user_error(PROG, args.debug):
    if not args.out.endswith(".npz"):
      raise ValueError(f"--out {args.out}: expected a .npz file name")
    paths = frame_files.list_inputs(args.input)
    reference = frame_files.read_array(args.reference) if args.reference else None
    encoder = inference.load_encoder(args.run, args.step)
    result = embed_files(encoder, paths, args.sensor, reference, args.batch_size, args.skip_bad)
    if not result["names"]:
      raise ValueError(f"--input {args.input}: no {args.sensor} frames to embed "
                       f"({result['other_sensor']} file(s) of the other sensor, "
                       f"{len(result['skipped'])} skipped)")
    write_npz(args.out, result, args.sensor, encoder.identity())
  print(f"Wrote {args.out}: {len(result['names'])} {args.sensor} frame(s) from {len(paths)} file(s)"
        f"; {len(result['skipped'])} skipped, {result['other_sensor']} of the other sensor",
        file=sys.stderr)
  return result


def run() -> None:
  runtime.setup()
  common.show_warnings_as(PROG)  # `cttp-...: warning: ...`, one line each.
  main(sys.argv[1:])


if __name__ == "__main__":
  run()
