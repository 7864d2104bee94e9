"""Every ordered pair of the dataset's K sensors, as K x K matrices (pair_matrix.py).

A writer: the matrices are of the figures the other evaluators compute, read
where they were computed in this evaluation (base.once) and computed once here
otherwise. For each setting (base.SETTINGS): the linear probe and the per-finger
pose heads of each training sensor scored on every test sensor
(base.setting_heads: linear_probe.pairwise_classification, pose.pairwise_pose);
cross-sensor retrieval R@1 of every (query, gallery) pair of distinct sensors
(retrieval.split_retrieval); and alignment, modality gap and sensor mixing of
every unordered pair (alignment.split_pairs). Heads read `feature`; retrieval
and alignment read z, the contrastive space, as the alignment evaluator's summary
does. With the settings of the linear_probe, pose and alignment evaluators
(configs.common.add_sensor_pairs_eval) its cells are their figures.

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


def setting_report(features: Mapping, setting: str, config,
                   context: base.Context | None = None) -> dict[str, Any]:
  """The four kinds of matrices of one setting (heads on its training split, scored on
  its test split), from the figures this evaluation holds (`context`) or computes."""
  classification, _, sensors = base.setting_heads(
      features, setting, linear_probe_eval.pairwise_classification, config.feature,
      config.probe, config.seed, context)
  pose, _, _ = base.setting_heads(features, setting, pose_eval.pairwise_pose, config.feature,
                                  config.pose, config.seed, context)
  test_split = base.SETTINGS[setting][1]
  retrieval = retrieval_eval.split_retrieval(features, test_split, ALIGNMENT_KEY,
                                             gallery_size=config.gallery_size, seed=config.seed,
                                             context=context)
  alignment = alignment_eval.split_pairs(features, test_split, ALIGNMENT_KEY, k_mixing=config.k,
                                         seed=config.seed, context=context)
  gallery = retrieval.get("gallery_size")  # None with one sensor: no pair to retrieve.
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
  base.sensors_of(features, splits(config))  # Every split the same sensors, or a clear error.
  out = {}
  for setting in base.SETTINGS:
    out[setting] = setting_report(features, setting, config, context)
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
