"""Experiment presets: which dataset, which training config, how long.

  demo:  simulate and build the demo dataset, CPU-sized CTTP, minutes per run.
  tiny:  the same chain on the tiny dataset and model, seconds per run (tests).
  paper: the authors' settings (configs/paper.py) on the full simulated or the
         real dataset, for a GPU.
"""

from __future__ import annotations

import dataclasses

import ml_collections

from cttp_jax.configs import demo as demo_config
from cttp_jax.configs import paper as paper_config
from cttp_jax.configs import tiny as tiny_config

_CONFIGS = {"demo": demo_config, "paper": paper_config, "tiny": tiny_config}


@dataclasses.dataclass(frozen=True)
class Preset:
  name: str
  dataset_config: str  # synthetic_touch config built when no --data-dir is given.
  batch_sizes: tuple[int, ...]
  # Every run of a sweep sees the same number of examples whatever its batch
  # size: this many passes over the train split.
  train_epochs: float
  seeds: tuple[int, ...]
  # T3 baselines: the argument of cttp_jax/configs/t3.py (size, steps and batch
  # come with the size; baselines.py adds mode and seed).
  t3_config: str = "size=demo"

  def training_config(self) -> ml_collections.ConfigDict:
    return _CONFIGS[self.name].get_config()


PRESETS = {
    "demo": Preset("demo", "demo", (16, 32, 64, 128, 256), 10, (42,),
                   t3_config="size=demo"),
    # The authors' 100 epochs; T3 as docs/paper_settings.md §2.
    "paper": Preset("paper", "full", (16, 32, 64, 128, 256), 100, (42,),
                    t3_config="size=paper"),
    # Seconds per run, for tests: the whole chain on the tiny dataset.
    "tiny": Preset("tiny", "tiny", (16, 32), 1, (42,),
                   t3_config="size=tiny,image_size=16"),
}


def get_preset(name: str) -> Preset:
  if name not in PRESETS:
    raise ValueError(f"Unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
  return PRESETS[name]
