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
from cttp_jax.models import t3 as t3_lib

_CONFIGS = {"demo": demo_config, "paper": paper_config, "tiny": tiny_config}
# A small T3 for CPU: one stem block per sensor and a 3-block trunk.
# Its image size follows the demo config, so both see the same inputs.
_T3_DEMO = dict(patch_size=8, embed_dim=64, num_heads=4, encoder_depth=1, trunk_depth=3,
                mlp_ratio=4.0, image_size=demo_config.get_config().data.image_size,
                mask_ratio=0.4, decoder_dim=64, decoder_depth=2, decoder_heads=4)


@dataclasses.dataclass(frozen=True)
class Preset:
  name: str
  dataset_config: str  # synthetic_touch config built when no --data-dir is given.
  batch_sizes: tuple[int, ...]
  # Every run of a sweep sees the same number of examples whatever its batch
  # size: this many passes over the train split.
  train_epochs: float
  seeds: tuple[int, ...]
  # T3 baselines: model settings, pretraining steps and batch.
  t3: dict = dataclasses.field(default_factory=dict)
  t3_steps: int = 0
  t3_batch_size: int = 64

  def training_config(self) -> ml_collections.ConfigDict:
    return _CONFIGS[self.name].get_config()


PRESETS = {
    "demo": Preset("demo", "demo", (16, 32, 64, 128, 256), 10, (42,),
                   t3=dict(_T3_DEMO), t3_steps=600, t3_batch_size=64),
    # The authors' 100 epochs; T3 as docs/paper_settings.md §2.
    "paper": Preset("paper", "full", (16, 32, 64, 128, 256), 100, (42,),
                    t3=t3_lib.t3_paper_config(), t3_steps=30_000, t3_batch_size=128),
    # Seconds per run, for tests: the whole chain on the tiny dataset.
    "tiny": Preset("tiny", "tiny", (16, 32), 1, (42,),
                   t3=dict(t3_lib.t3_tiny_config(), image_size=16), t3_steps=10,
                   t3_batch_size=16),
}


def get_preset(name: str) -> Preset:
  if name not in PRESETS:
    raise ValueError(f"Unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
  return PRESETS[name]
