"""The TFDS builders (synthetic_touch, touch2touch) and what they print while building."""

from __future__ import annotations

import os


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
