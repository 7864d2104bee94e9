"""What the sweep and baselines presets share: the preset argument, its dataset and
its training config.

  demo:  simulate and build the demo dataset, CPU-sized CTTP, minutes per run.
  tiny:  the same chain on the tiny dataset and model, seconds per run (tests).
  reference: the CPU scale at which CTTP is studied (docs/reports/scaling/report.md): the large
         simulated dataset, cttp_jax/configs/reference.py; the sweep took 44 min (and
         29 min more for --schedule steps) on the 2-core Xeon on 2026-12-15
         (docs/reports/sweep_reference/report.md).
  main:  the README's main job: the `xlarge` simulated data built from nothing, the best
         label-free setting (cttp_jax/configs/reference_pose_grouped.py) at batches 128
         and 256 and the authors' setting at 128, one seed, 64,000 pairs a run.
  xlarge: the reference scale with the real data's number of grasps (the `xlarge`
         simulated dataset, 19,350 train pairs; cttp_jax/configs/reference.py):
         about 16 minutes a run at batch 128 on 2 cores.
  paper: the authors' settings (cttp_jax/configs/paper.py) on the full simulated
         or the real dataset, for a GPU.
"""

import ml_collections

from cttp_jax.configs import loader

# preset -> (synthetic_touch config built when no --data-dir is given,
#            training config: a name in cttp_jax/configs, optionally ":arg").
PRESETS = {"demo": ("demo", "demo"), "tiny": ("tiny", "tiny"), "paper": ("full", "paper"),
           "reference": ("large", "reference"), "xlarge": ("xlarge", "reference"),
           "main": ("xlarge", "reference_pose_grouped")}


def preset_config(arg: str | None) -> ml_collections.ConfigDict:
  """`arg` ("demo", "preset=tiny", ...) -> ConfigDict(preset, dataset, train_config)."""
  name = loader.parse_arg(arg, preset="demo").preset
  if name not in PRESETS:
    raise loader.ConfigError(f"Unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
  dataset, train_config = PRESETS[name]
  return ml_collections.ConfigDict({"preset": name, "dataset": dataset,
                                    "train_config": train_config})
