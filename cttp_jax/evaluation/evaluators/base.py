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

Every evaluator reads every sensor the features hold: its per-direction figures
cover each ordered pair of them, named by the registry (data_prep/sensors.py
`direction`, 'B->G'); pooled figures (within / across, a summary's means, a
one-pair report) are over `pooled_sensors`. What several evaluators read (the
heads of each training sensor, retrieval, each pair's alignment) is computed once
per evaluation (`once`), so the sensor_pairs evaluator only writes matrices.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Hashable, Iterable, Mapping, Sequence, TypeVar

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
HEAD_FIELDS = ("learning_rate", "epochs", "batch_size")  # Adam on a head: probe or pose MLP.
T = TypeVar("T")


@dataclasses.dataclass(frozen=True)
class Context:
  """What an evaluator may need beyond features and settings."""
  name: str = "CTTP"  # The method, for titles and file names.
  out_dir: str | None = None  # Where evaluators that draw write their files.
  tool_names: Sequence[str] | None = None
  # The dataset's metadata (tool lists, split seed and permutation: the paper protocol
  # rebuilds the authors' row order from it).
  dataset_metadata: Mapping[str, Any] | None = None
  # What evaluators computed for these features, by `once`'s keys: registry.evaluate_features
  # gives each evaluation its own; None (an evaluator called alone) keeps nothing.
  shared: dict | None = dataclasses.field(default=None, compare=False, repr=False)


def once(context: Context | None, key: Hashable, compute: Callable[[], T]) -> T:
  """compute(), or what it gave for `key` earlier in this evaluation (context.shared):
  a figure several evaluators read is computed once. `key` names the computation and
  every setting it depends on; the features are the evaluation's. Callers only read
  the value (it is shared)."""
  shared = getattr(context, "shared", None)
  if shared is None:
    return compute()
  if key not in shared:
    shared[key] = compute()
  return shared[key]


def sensors_of(features: Mapping[str, Mapping], split_names: Sequence[str]) -> list[str]:
  """The sensors every split holds, in the first split's order; raises if they differ."""
  first = list(features[split_names[0]])
  for split in split_names[1:]:
    if set(features[split]) != set(first):
      raise ValueError(f"split {split!r} has sensors {sorted(features[split])}, "
                       f"{split_names[0]!r} has {sorted(first)}; every split needs the same.")
  return first


def pooled_sensors(sensors: Sequence[str]) -> list[str]:
  """The sensors whose directions pooled figures are over: Touch2Touch's pair where
  `sensors` holds it (a three-sensor run's within / across then compare with a
  two-sensor run's, as the sensor-count study compares them), else all of `sensors`."""
  if set(sensors_lib.TOUCH2TOUCH) <= set(sensors):
    return list(sensors_lib.TOUCH2TOUCH)
  return list(sensors)


def pooled_pair(sensors: Sequence[str]) -> tuple[str, str]:
  """The two sensors of a one-pair figure (the alignment report, the insertion proxy,
  partners' chance): the first two of pooled_sensors."""
  pooled = pooled_sensors(sensors)
  if len(pooled) < 2:
    raise ValueError(f"a figure of two sensors needs two, the features hold {list(sensors)}")
  return pooled[0], pooled[1]


def _is_across(label: Any) -> bool:
  parts = label.split("->") if isinstance(label, str) else []
  return len(parts) == 2 and parts[0] != parts[1]


def pooled_labels(found: Iterable[str]) -> list[str]:
  """The across-sensor directions among a result's keys ('B->G', ...) that a summary
  averages: pooled_sensors' rule on the labels (results name directions, not sensors)."""
  labels = [k for k in found if _is_across(k)]
  pair = sensors_lib.direction_labels(sensors_lib.TOUCH2TOUCH)["across"]
  return pair if set(pair) <= set(labels) else labels


def pooled_mean(found: Mapping[str, Any], read: Callable[[Any], float]) -> float:
  """The mean of read(found[direction]) over found's pooled_labels (a summary's figure)."""
  values = [read(found[d]) for d in pooled_labels(found)]
  return sum(values) / len(values)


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


def train_major(train: Iterable[str]) -> list[tuple[str, str]]:
  """Each training sensor with itself first, then the others: the order results.json has
  always had (B->B, B->G, G->G, G->B)."""
  train = list(train)
  return [(s, d) for s in train for d in [s] + [x for x in train if x != s]]


def head_kwargs(head: Mapping[str, Any], seed: int) -> dict[str, Any]:
  """Keyword arguments of probes.fit_linear_probe / fit_pose_head from settings."""
  return {**{k: head[k] for k in HEAD_FIELDS}, "seed": seed}


def setting_heads(features: Mapping, setting: str, pairwise, feature: str,
                  head: Mapping[str, Any], seed: int, context: Context | None
                  ) -> tuple[Any, dict[str, Mapping], list[str]]:
  """(found, test features, sensors) of one setting (SETTINGS): found =
  pairwise(train, test, feature, **head_kwargs(head, seed)), heads trained on the
  setting's training split and scored on its test split, every sensor of both
  (linear_probe.pairwise_classification, pose.pairwise_pose); once per evaluation,
  so linear_probe / pose and sensor_pairs read the same heads."""
  train_split, test_split = SETTINGS[setting]
  sensors = sensors_of(features, (train_split, test_split))
  train = {s: features[train_split][s] for s in sensors}
  test = {s: features[test_split][s] for s in sensors}
  kw = head_kwargs(head, seed)
  found = once(context, (pairwise, setting, tuple(sensors), feature, tuple(sorted(kw.items()))),
               lambda: pairwise(train, test, feature, **kw))
  return found, test, sensors


def head_splits(config) -> tuple[str, ...]:
  """The splits the per-setting heads read: both settings' training and test splits."""
  del config
  return SETTING_SPLITS
