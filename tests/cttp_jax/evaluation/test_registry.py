"""The evaluator registry on hand-made features: names, settings, merging, and the
kNN and retrieval evaluators against independent references."""

from __future__ import annotations

import ml_collections
import numpy as np
import pytest
from sklearn.neighbors import KNeighborsClassifier

from cttp_jax.configs import tiny
from cttp_jax.evaluation import registry
from cttp_jax.evaluation.evaluators import base

SPLITS = {"train": 60, "unseen_grasps_test": 30, "unseen_tools_val": 24, "unseen_tools_test": 20}


def _features(seed=0, dim=6):
  """{split: {sensor: feats}}: two tools, each sensor a noisy copy of a shared code."""
  rng = np.random.default_rng(seed)
  out = {}
  for split, n in SPLITS.items():
    tool = rng.integers(0, 2, n)
    code = rng.normal(size=(n, dim)) + 1.5 * tool[:, None]
    labels = {"tool": tool, "finger": rng.integers(0, 2, n), "pose": rng.normal(size=(n, 3)),
              "grasp_id": np.arange(n)}
    out[split] = {s: {"h": code + rng.normal(scale=0.8, size=code.shape),
                      "z": code + rng.normal(scale=0.8, size=code.shape), **labels}
                  for s in ("bubble", "gelslim")}
  return out


def test_unknown_evaluator_lists_the_known_ones():
  evals = ml_collections.ConfigDict({"retrieval": {"split": "train", "gallery_size": 8, "seed": 0},
                                     "knn_accuracy": {"k": 3}})
  known = ("known: alignment, insertion, knn, linear_probe, paper_probe, partners, pose, retrieval, "
           "sensor_pairs, tsne")
  with pytest.raises(registry.EvalConfigError, match=f"unknown evaluator 'knn_accuracy'; {known}"):
    registry.evaluate_features(_features(), evals)
  with pytest.raises(registry.EvalConfigError, match="unknown evaluator 'bogus'"):
    registry.select(tiny.get_config().evals, exclude=("bogus",))
  with pytest.raises(registry.EvalConfigError, match="config.evals has no knn"):
    registry.select(ml_collections.ConfigDict({"alignment": tiny.get_config().evals.alignment}),
                    ["knn"])


def test_wrong_settings_name_the_evaluator_and_fields():
  evals = tiny.get_config().evals
  with evals.unlocked():
    evals.knn = {"feature": "h", "neighbours": 3}
  with pytest.raises(registry.EvalConfigError,
                     match=r"config.evals.knn: missing \['k'\], unknown \['neighbours'\]"):
    registry.check(evals)


def test_the_training_configs_evals_are_valid_and_read_the_four_splits():
  evals = tiny.get_config().evals
  registry.check(evals)
  assert set(registry.required_splits(evals)) == set(SPLITS)
  assert registry.required_splits(registry.select(evals, ["retrieval"])) == ("unseen_grasps_test",)


def _sklearn_knn(train, test, k):
  clf = KNeighborsClassifier(n_neighbors=k, metric="cosine", algorithm="brute")
  return float(np.mean(clf.fit(train["h"], train["tool"]).predict(test["h"]) == test["tool"]))


def test_knn_evaluator_matches_sklearn():
  feats = _features()
  evals = ml_collections.ConfigDict({"knn": {"feature": "h", "k": 5}})  # 2 tools, odd k: no ties.
  results = registry.evaluate_features(feats, evals)
  assert set(results) == {"knn"}
  for setting, (train_split, test_split) in base.SETTINGS.items():
    got = results["knn"][setting]
    train, test = feats[train_split], feats[test_split]
    for direction, (src, dst) in {"B->B": ("bubble", "bubble"), "G->G": ("gelslim", "gelslim"),
                                  "B->G": ("bubble", "gelslim"), "G->B": ("gelslim", "bubble")}.items():
      assert got[direction] == pytest.approx(_sklearn_knn(train[src], test[dst], 5)), direction
    assert got["within"] == pytest.approx(0.5 * (got["B->B"] + got["G->G"]))
    assert got["across"] == pytest.approx(0.5 * (got["B->G"] + got["G->B"]))
  assert 0.6 < results["knn"]["unseen_grasps"]["within"]  # The tools are separable.
  summary = registry.summarise(results)
  assert summary == {f"{s}/knn_{kind}": 100 * results["knn"][s][kind]
                     for s in base.SETTINGS for kind in ("within", "across")}


def test_retrieval_evaluator_on_identical_and_shuffled_sensors():
  feats = _features()
  split = feats["unseen_grasps_test"]
  split["gelslim"] = dict(split["gelslim"], h=split["bubble"]["h"] * 3.0, z=split["bubble"]["z"])
  evals = ml_collections.ConfigDict(
      {"retrieval": {"split": "unseen_grasps_test", "gallery_size": 16, "seed": 0}})
  r = registry.evaluate_features(feats, evals)["retrieval"]
  assert r["split"] == "unseen_grasps_test"
  for key in ("h", "z"):  # Each row's partner is itself (up to scale): rank 1 always.
    assert r[key]["B->G"]["R@1"] == r[key]["G->B"]["R@1"] == 1.0
    assert r[key]["gallery_size"] == 16 and r[key]["chance_R@1"] == 1 / 16
  assert registry.summarise({"retrieval": r}) == {"retrieval/h_R@1": 100.0,
                                                  "retrieval/z_R@1": 100.0}


def test_results_merge_the_evaluators_parts():
  feats = _features()
  evals = registry.select(tiny.get_config().evals, ["alignment", "linear_probe"])
  results = registry.evaluate_features(feats, evals)
  assert set(results) == {"alignment", "classification", "feature"}
  assert set(results["alignment"]) == {"unseen_grasps", "unseen_tools"}
  assert set(results["alignment"]["unseen_tools"]) == {"h", "z"}
  summary = registry.summarise(results)
  assert summary["unseen_grasps/within"] == 100 * results["classification"]["unseen_grasps"]["within"]
  assert summary["unseen_tools/chance"] == pytest.approx(50.0)  # Two tools.
  assert "insertion_successes" not in summary  # Insertion did not run.
  with pytest.raises(ValueError, match="needs an output directory"):
    registry.evaluate_features(feats, registry.select(tiny.get_config().evals, ["tsne"]))
