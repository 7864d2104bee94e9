"""synthetic_touch: simulated paired GelSlim / Soft Bubble touches.

Build without TensorFlow:   cttp-data build synthetic --config demo --data-dir DIR
Build with the TFDS CLI:    tfds build data_prep/builders/synthetic_touch --config demo --data_dir DIR
"""

from __future__ import annotations

import dataclasses

import tensorflow_datasets as tfds

from data_prep import builders
from data_prep import norm_stats
from data_prep import records
from data_prep import schema
from data_prep import sensors as sensors_lib
from data_prep import splits as splits_lib
from data_prep import synthetic_examples
from data_prep.simulator import presets
from data_prep.simulator import tools as tools_lib


@dataclasses.dataclass
class SyntheticTouchConfig(tfds.core.BuilderConfig):
  """Names a simulator preset (data_prep/simulator/presets.py)."""
  split_seed: int = splits_lib.SEED


class Builder(builders.Announced, tfds.core.GeneratorBasedBuilder):
  """Simulated paired touches, one example per finger of each grasp."""

  SOURCE = "simulated; nothing is downloaded"

  VERSION = tfds.core.Version("2.0.0")
  RELEASE_NOTES = {
      "1.0.0": "Initial release: 12 tools, Bubble + GelSlim from one contact geometry.",
      "2.0.0": "splits: grasp-level. One permutation per subset over all tools' grasps, "
               "shared by both fingers, seed 0, as the authors split (docs/paper_settings.md "
               "§1); 1.0.0 split each tool and finger apart, so a grasp's two fingers could "
               "land in train and test. cttp_stats.json is written at build time. "
               "Simulator matched to the authors' real sample frames (docs/simulator.md, "
               "data_prep/validation/sim_vs_real.py): the tool is held near its long edge so that edge "
               "crosses both sensors' views; it pivots on the edge; the views follow the "
               "authors' alignment; the left finger's images are flipped vertically (sensors "
               "mounted turned 180 degrees) instead of mirrored; Bubble noise is mostly white; "
               "GelSlim bands are broad and soft, with dark markers on a 1.66 mm grid. Images "
               "differ from 1.0.0.",
  }
  BUILDER_CONFIGS = [
      SyntheticTouchConfig(name="demo", description="12 tools x 84 grasps, reduced resolution (CPU demo)."),
      SyntheticTouchConfig(name="large", description="12 tools x 336 grasps at the demo's resolution (reference sweep)."),
      SyntheticTouchConfig(name="full", description="12 tools x 1344 grasps at the real sensors' resolution."),
      SyntheticTouchConfig(name="tiny", description="12 tools x 42 grasps, small images (tests)."),
      # Three sensors: the same grasps and images, plus a simulated DIGIT (docs/sensors.md).
      SyntheticTouchConfig(name="demo3", description="demo plus a simulated DIGIT."),
      SyntheticTouchConfig(name="large3", description="large plus a simulated DIGIT (sensor-count study)."),
      SyntheticTouchConfig(name="full3", description="full plus a simulated DIGIT at 320 x 240."),
      SyntheticTouchConfig(name="tiny3", description="tiny plus a simulated DIGIT (tests)."),
      # Sensitivity axes of the identity study: large with one thing changed.
      SyntheticTouchConfig(name="xlarge", description="12 tools x 1344 grasps (the real count) at large's resolution."),
      SyntheticTouchConfig(name="large_relief0.5", description="large with ridges and grooves half as tall / deep."),
      SyntheticTouchConfig(name="large_relief2", description="large with ridges and grooves twice as tall / deep."),
      SyntheticTouchConfig(name="large_pose0.5", description="large with grasp poses half as spread (theta, y, z)."),
      SyntheticTouchConfig(name="tiny_relief2", description="tiny with twice the relief (tests)."),
      # More tools for pretraining: the same twelve tools' splits, plus nine more in a split
      # of their own (extra_tools_train) that only pretraining reads.
      SyntheticTouchConfig(name="xlarge_tools", description="xlarge plus 9 pretraining-only tools x 1344 grasps."),
      SyntheticTouchConfig(name="tiny_tools", description="tiny plus 9 pretraining-only tools (tests)."),
  ]
  DEFAULT_CONFIG_NAME = "demo"

  def __init__(self, *, file_format=None, num_workers: int | None = None, **kwargs):
    # array_record by default: the input pipeline needs random access.
    super().__init__(file_format=file_format or "array_record", **kwargs)
    self._num_workers = num_workers  # None: one per core.

  @property
  def sim_config(self):
    return presets.get_preset(self.builder_config.name)

  def _info(self) -> tfds.core.DatasetInfo:
    sim = self.sim_config
    shapes = synthetic_examples.sensor_shapes(sim)
    extra = presets.extra_tools(self.builder_config.name)
    return self.dataset_info_from_configs(
        # Extra tools after the twelve, so that those keep their labels.
        features=schema.features(tools_lib.TOOL_NAMES + extra, shapes),
        supervised_keys=None,
        homepage="https://www.mmintlab.com/research/cttp/",
        metadata=tfds.core.MetadataDict(
            seen_tools=list(tools_lib.SEEN_TOOLS),
            unseen_tools=list(tools_lib.UNSEEN_TOOLS),
            **({"extra_tools": list(extra), "extra_tools_split": presets.EXTRA_TOOLS_SPLIT}
               if extra else {}),
            bubble_pitch_mm=sim.bubble.grid.pitch_mm,
            gelslim_pitch_mm=sim.gelslim.grid.pitch_mm,
            num_grasps_per_tool=sim.num_grasps,
            sim_seed=sim.seed,
            source="simulator",
            sensors=sensors_lib.metadata_entries(shapes),
        ),
    )

  def _split_generators(self, dl_manager: tfds.download.DownloadManager):
    del dl_manager  # Nothing to download: everything is rendered.
    grasps = range(self.sim_config.num_grasps)
    backend = splits_lib.default_backend()
    assignment = splits_lib.assign_splits(
        {tool: grasps for tool in tools_lib.TOOL_NAMES}, tools_lib.SEEN_TOOLS,
        tools_lib.UNSEEN_TOOLS, seed=self.builder_config.split_seed, backend=backend)
    self.info.metadata.update(splits_lib.split_metadata(backend, self.builder_config.split_seed))
    empty = [split for split, items in assignment.items() if not items]
    if empty:
      raise ValueError(f"Config {self.builder_config.name!r} has too few grasps: split(s) "
                       f"{', '.join(empty)} would be empty")
    extra = presets.extra_tools(self.builder_config.name)
    if extra:  # Every grasp of each, in a split of their own: the twelve's splits are unchanged.
      assignment[presets.EXTRA_TOOLS_SPLIT] = [(tool, g) for tool in extra for g in grasps]
    return {split: self._generate_examples(grasps) for split, grasps in assignment.items()}

  def _generate_examples(self, grasps):
    items = [(tool, finger, g) for tool, g in grasps for finger in records.FINGER_NAMES]
    yield from synthetic_examples.generate(self.builder_config.name, items, self._num_workers)

  def download_and_prepare(self, **kwargs):
    super().download_and_prepare(**kwargs)
    norm_stats.ensure_stats(self.data_path)
