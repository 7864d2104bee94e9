"""Every ordered pair of the dataset's K sensors, as K x K matrices (pair_matrix.py).

For each setting (base.SETTINGS): one linear probe and one set of per-finger
pose heads per training sensor (linear_probe.pairwise_classification /
pairwise_pose), scored on every test sensor; cross-sensor retrieval R@1 of
every (query, gallery) pair of distinct sensors; and alignment, modality gap
and sensor mixing of every unordered pair (alignment.pair_alignment). Heads
read `feature`; retrieval and alignment read z, the contrastive space, as the
alignment evaluator's summary does. With two sensors the figures are those of
the linear_probe, pose, retrieval (z, on unseen_grasps_test) and alignment (z)
evaluators given the same settings.

Settings: feature, seed, the heads' `probe` and `pose` settings
(learning_rate / epochs / batch_size each), gallery_size (retrieval), k
(mixing). Writes results['sensor_pairs'][setting] = {'sensors', 'feature',
'classification', 'pose', 'retrieval', 'alignment'} (matrices, JSON-able
lists) and, with context.out_dir, sensor_pairs_<setting>.png and .md there.
"""

from __future__ import annotations

import os
from typing import Any, Mapping

from data_prep import pose as pose_lib
from cttp_jax.evaluation import pair_matrix
from cttp_jax.evaluation.evaluators import alignment as alignment_eval
from cttp_jax.evaluation.evaluators import base
from cttp_jax.evaluation.evaluators import linear_probe as linear_probe_eval
from cttp_jax.evaluation.evaluators import pose as pose_eval
from cttp_jax.evaluation.evaluators import retrieval as retrieval_eval

RESULT_KEY = "sensor_pairs"
FIELDS = ("feature", "seed", "probe", "pose", "gallery_size", "k")
ALIGNMENT_KEY = "z"

splits = base.head_splits


def sensors_of(features: Mapping[str, Mapping], split_names) -> list[str]:
  """The sensors every split holds, in the first split's order; raises if they differ."""
  first = list(features[split_names[0]])
  for split in split_names[1:]:
    if set(features[split]) != set(first):
      raise ValueError(f"sensor_pairs: split {split!r} has sensors {sorted(features[split])}, "
                       f"{split_names[0]!r} has {sorted(first)}; every split needs the same.")
  return first


def setting_report(train: Mapping, test: Mapping, sensors, config) -> dict[str, Any]:
  """The four kinds of matrices of one setting (heads on train, scored on test)."""
  train = {s: train[s] for s in sensors}
  test = {s: test[s] for s in sensors}
  classification = linear_probe_eval.pairwise_classification(
      train, test, config.feature, **base.head_kwargs(config.probe, config.seed))
  pose = pose_eval.pairwise_pose(train, test, config.feature,
                              **base.head_kwargs(config.pose, config.seed))
  pairs = pair_matrix.unordered_pairs(sensors)
  retrieval = retrieval_eval.pairwise_retrieval({s: test[s][ALIGNMENT_KEY] for s in sensors},
                                         gallery_size=config.gallery_size, seed=config.seed)
  alignment = {(a, b): alignment_eval.pair_alignment(test[a], test[b], ALIGNMENT_KEY,
                                              k_mixing=config.k, seed=config.seed,
                                              sensors=(a, b)) for a, b in pairs}
  gallery = min((r["gallery_size"] for r in retrieval.values()), default=None)
  return {
      "sensors": list(sensors),
      "feature": config.feature,
      "classification": {**pair_matrix.classification_matrix(classification["pairs"]),
                         "chance_uniform": classification["chance_uniform"],
                         "chance_majority": classification["chance_majority"],
                         "num_classes": classification["num_classes"]},
      "pose": pair_matrix.pose_matrices(pose["pairs"]),
      "retrieval": {**pair_matrix.retrieval_matrix(retrieval, sensors), "key": ALIGNMENT_KEY,
                    "gallery_size": gallery,
                    "chance_R@1": None if gallery is None else 1.0 / gallery},
      "alignment": pair_matrix.alignment_matrices(alignment, sensors),
  }


def _matrices(report: Mapping) -> list[tuple[dict, tuple[str, str]]]:
  """(matrix, (row label, column label)) in the order drawn and tabulated."""
  heads, search = ("train", "test"), ("query", "gallery")
  out = [(report["classification"], heads)]
  out += [(report["pose"][axis], heads) for axis in pose_lib.POSE_FIELDS]
  out += [(report["retrieval"], search)]
  out += [(m, ("sensor", "sensor")) for m in report["alignment"].values()]
  return out


def write_files(report: Mapping, out_dir: str, setting: str, method: str) -> tuple[str, str]:
  """sensor_pairs_<setting>.png and .md in out_dir; returns their paths."""
  os.makedirs(out_dir, exist_ok=True)
  found = _matrices(report)
  title = (f"{method}: sensor pairs, {setting.replace('_', ' ')} "
           f"(heads on {report['feature']}, retrieval and alignment on {ALIGNMENT_KEY})")
  stem = os.path.join(out_dir, f"{RESULT_KEY}_{setting}")
  png = pair_matrix.heatmaps([m for m, _ in found], f"{stem}.png", title,
                             axis_labels=[labels for _, labels in found])
  md = pair_matrix.write_markdown(f"{stem}.md",
                                  [(m, f"{r} \\ {c}") for m, (r, c) in found], title)
  return png, md


def evaluate(features: Mapping, config, context: base.Context) -> dict[str, Any]:
  sensors = sensors_of(features, splits(config))
  out = {}
  for setting, (train_split, test_split) in base.SETTINGS.items():
    out[setting] = setting_report(features[train_split], features[test_split], sensors, config)
    if context.out_dir:
      write_files(out[setting], context.out_dir, setting, context.name)
  return {RESULT_KEY: out}


def _cells(m: Mapping, join: str = "->", upper_only: bool = False):
  """(name 'row->col', value) of a matrix's cells that apply."""
  for i, row in enumerate(m["rows"]):
    for j, col in enumerate(m["cols"]):
      if m["value"][i][j] is not None and not (upper_only and j <= i):
        yield f"{row}{join}{col}", m["scale"] * m["value"][i][j]


def summary_key(setting: str, metric: str, src: str, dst: str) -> str:
  """The flat figure of one ordered pair's cell, e.g. metric 'acc', 'R@1'."""
  return f"{RESULT_KEY}/{setting}/{metric}/{src}->{dst}"


def summarise(results: Mapping[str, Any]) -> dict[str, float]:
  """Flat figures per cell, e.g. 'sensor_pairs/unseen_grasps/acc/bubble->digit' (percent,
  with its 95% bootstrap interval as '..._ci_low' and '..._ci_high')."""
  out = {}
  for setting, report in results[RESULT_KEY].items():
    prefix = f"{RESULT_KEY}/{setting}"
    m = report["classification"]
    for pair, value in _cells(m):
      out[f"{prefix}/acc/{pair}"] = value
    for i, row in enumerate(m["rows"]):
      for j, col in enumerate(m["cols"]):
        if m["ci95"] and m["ci95"][i][j] is not None:
          low, high = m["ci95"][i][j]
          out[f"{prefix}/acc/{row}->{col}_ci_low"] = m["scale"] * low
          out[f"{prefix}/acc/{row}->{col}_ci_high"] = m["scale"] * high
    for axis, m in report["pose"].items():
      for pair, value in _cells(m):
        out[f"{prefix}/pose_mae_{axis}/{pair}"] = value
    for pair, value in _cells(report["retrieval"]):
      out[f"{prefix}/R@1/{pair}"] = value
    for name, m in report["alignment"].items():  # Symmetric: each unordered pair once.
      for pair, value in _cells(m, join="-", upper_only=True):
        out[f"{prefix}/{name}/{pair}"] = value
  return out
