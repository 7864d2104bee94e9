"""The TFDS builders (synthetic_touch, touch2touch) and what they print while building."""

from __future__ import annotations

import os
import shlex
from typing import Any, Mapping


def dataset_name(builder) -> str:
  """'name/config version' of a builder's dataset, e.g. 'synthetic_touch/tiny 2.0.0'."""
  info = builder.info
  config = f"/{info.config_name}" if info.config_name else ""
  return f"{info.name}{config} {info.version}"


class Announced:
  """Mixin for a tfds.core.DatasetBuilder: the two lines a build prints say where the data
  comes from (SOURCE) instead of TFDS's 'Downloading and preparing dataset ...' and
  'Dataset ... downloaded and prepared to ...' (its _log_download_bytes and
  _log_download_done hooks, tensorflow-datasets 4.9), which are wrong here: nothing is
  downloaded. `cttp-data build` and `tfds build` print the same lines."""

  SOURCE = ""  # Overridden, e.g. "simulated; nothing is downloaded".

  def _log_download_bytes(self) -> None:
    print(f"Building {dataset_name(self)} ({self.SOURCE}) in {os.fspath(self.data_dir)} ...",
          flush=True)

  def _log_download_done(self) -> None:
    print(f"Built {dataset_name(self)} ({self.SOURCE}) at {os.fspath(self.data_dir)}",
          flush=True)


# The --resolution of `cttp-data build touch2touch` whose image sizes are not the real ones.
_PRESET_RESOLUTIONS = ("tiny", "demo")


def rebuild_command(name: str, config: str | None, metadata: Mapping[str, Any],
                    data_dir: str) -> str | None:
  """The `cttp-data build ...` command that builds a dataset again into `data_dir` (a
  damaged one is replaced: cttp-data build checks what it finds), from its TFDS name,
  config and metadata; None for a dataset these builders did not make."""
  if name == "synthetic_touch":
    return f"cttp-data build synthetic --config {config} --data-dir {shlex.quote(data_dir)}"
  if name != "touch2touch":
    return None
  manual = metadata.get("manual_dir")
  command = (f"cttp-data build touch2touch --manual-dir "
             f"{shlex.quote(manual) if manual else 'RAW'} --data-dir {shlex.quote(data_dir)}")
  shapes = (list(metadata.get("bubble_shape", ())), list(metadata.get("gelslim_shape", ())))
  from data_prep.simulator import presets  # pylint: disable=g-import-not-at-top
  for resolution in _PRESET_RESOLUTIONS:
    preset = presets.get_preset(resolution)
    if shapes == (list(preset.bubble.grid.shape), list(preset.gelslim.grid.shape)):
      command += f" --resolution {resolution}"
  if metadata.get("skip_bad"):
    command += " --skip-bad"
  return command if manual else command + " (RAW: the folder of .pt files it was built from)"
