"""What every evaluator shares: its interface, the paper's two settings, its context.

An evaluator is a module of this package with
  * `RESULT_KEY`: the key of results.json it writes (linear_probe also writes
    'feature', the features the paper's tables are on);
  * `FIELDS`: the names of its settings (one entry of config.evals), all required;
  * `splits(config) -> tuple[str, ...]`: the dataset splits whose features it reads;
  * `evaluate(features, config, context) -> dict`: its part of results.json, from
    features {split: {sensor: {'h', 'z', 'tool', 'finger', 'pose', 'grasp_id'}}}
    (cttp_jax/evaluation/features.py) and its settings `config`;
  * optionally `summarise(results) -> {name: float}`: flat figures (percent for
    accuracies) read back from results.json, for sweeps and bar plots.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Sequence

import numpy as np

from data_prep import sensors as sensors_lib

# setting -> (training split of the heads, test split), docs/paper_settings.md §2.
SETTINGS = {"unseen_grasps": ("train", "unseen_grasps_test"),
            "unseen_tools": ("unseen_tools_val", "unseen_tools_test")}
SETTING_SPLITS = ("train", "unseen_grasps_test", "unseen_tools_val", "unseen_tools_test")
# The held-out splits read from validation data only (registry.run_evals' split_map), for
# learning curves and for choosing settings, so the test splits are read once, for the
# final figures: unseen grasps from unseen_grasps_val; for unseen tools, heads trained
# on one half of unseen_tools_val's grasps and tested on the other (features.grasp_half).
VALIDATION_SPLITS = {"unseen_grasps_test": "unseen_grasps_val",
                     "unseen_tools_val": "unseen_tools_val:a",
                     "unseen_tools_test": "unseen_tools_val:b"}
# Held-out data an evaluation reads: the test splits (final figures) or validation.
HELDOUT = {"test": {}, "val": VALIDATION_SPLITS}
HEAD_FIELDS = ("learning_rate", "epochs", "batch_size")
# The paper's two sensors: what the two-sensor evaluators read (any K: sensor_pairs).
PAPER_SENSORS = sensors_lib.TOUCH2TOUCH  # Adam on a head: probe or pose MLP.


@dataclasses.dataclass(frozen=True)
class Context:
  """What an evaluator may need beyond features and settings."""
  name: str = "CTTP"  # The method, for titles and file names.
  out_dir: str | None = None  # Where evaluators that draw write their files.
  tool_names: Sequence[str] | None = None
  # The dataset's metadata (tool lists, split seed and permutation: the paper protocol
  # rebuilds the authors' row order from it).
  dataset_metadata: Mapping[str, Any] | None = None


def grasps_of(feats: Mapping, name: str) -> tuple[np.ndarray, np.ndarray]:
  """(tool, grasp_id) of a features dict: the bootstrap resamples these grasps."""
  missing = [k for k in ('tool', 'grasp_id') if k not in feats]
  if missing:
    raise KeyError(f'{name} features have no {missing} (keys: {sorted(feats)}); the '
                   'bootstrap over test grasps needs both.')
  return np.asarray(feats['tool']), np.asarray(feats['grasp_id'])


def check_sensors(train: Mapping, test: Mapping) -> None:
  if not train or not test:
    raise ValueError(f'Sensor pairs need at least one training and one test sensor, got '
                     f'train {list(train)} and test {list(test)}.')


def train_major(train: Mapping) -> list[tuple[str, str]]:
  """Each training sensor with itself first, then the others: the order results.json has
  always had (B->B, B->G, G->G, G->B)."""
  return [(s, d) for s in train for d in [s] + [x for x in train if x != s]]


def head_kwargs(head: Mapping[str, Any], seed: int) -> dict[str, Any]:
  """Keyword arguments of probes.fit_linear_probe / fit_pose_head from settings."""
  return {**{k: head[k] for k in HEAD_FIELDS}, "seed": seed}



def per_setting_heads(features: Mapping, config, fit_and_score,
                      sensors: Sequence[str] = PAPER_SENSORS) -> dict[str, Any]:
  """{setting: fit_and_score(train, test, key=..., **head settings)}, train / test being
  {sensor: feats} of `sensors` (the paper's two: a three-sensor run's K x K figures
  are the sensor_pairs evaluator's): heads trained on each setting's training split,
  scored on its test split (linear_probe.classification_directions, pose_directions)."""
  out = {}
  for setting, (train_split, test_split) in SETTINGS.items():
    train, test = features[train_split], features[test_split]
    out[setting] = fit_and_score({s: train[s] for s in sensors}, {s: test[s] for s in sensors},
                                 key=config.feature, **head_kwargs(config, config.seed))
  return out


def head_splits(config) -> tuple[str, ...]:
  """The splits the per-setting heads read: both settings' training and test splits."""
  del config
  return SETTING_SPLITS
