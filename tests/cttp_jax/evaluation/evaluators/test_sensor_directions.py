"""The evaluators on three sensors: every direction against numpy written out here, the
pooled figures on the Bubble and the GelSlim, each shared computation once, and two
sensors' results.json keys and summaries as they have always been.

Planted features: the tool's one-hot plus a pose latent plus noise. The Bubble and
the GelSlim carry the one-hot at the tool's place, the DIGIT one place on: a probe
trained on a sensor reads every sensor of its own kind of one-hot and gets every
row of the other kind wrong, so each direction's accuracy is known.
"""

import collections

import ml_collections
import numpy as np
import pytest

from cttp_jax.configs import common
from cttp_jax.evaluation import probes, registry
from cttp_jax.evaluation.evaluators import alignment, base, retrieval
from tests.cttp_jax.evaluation.evaluators import planted as planted_lib

SENSORS = ("bubble", "gelslim", "digit")
SHIFT = {"bubble": 0, "gelslim": 0, "digit": 1}  # Where each sensor puts the one-hot.
Z_SCALE = np.array([1.0, 1.0, 1.0, 0.5, 0.5, 0.5])  # z: another geometry than h.
# Every ordered pair of the three, by initials, written out.
DIRECTIONS = {"B->B": ("bubble", "bubble"), "G->G": ("gelslim", "gelslim"),
              "D->D": ("digit", "digit"), "B->G": ("bubble", "gelslim"),
              "B->D": ("bubble", "digit"), "G->B": ("gelslim", "bubble"),
              "G->D": ("gelslim", "digit"), "D->B": ("digit", "bubble"),
              "D->G": ("digit", "gelslim")}
ACROSS = [d for d, (a, b) in DIRECTIONS.items() if a != b]
EVALS = ("linear_probe", "pose", "knn", "retrieval", "alignment", "partners", "sensor_pairs")


def _split(num_grasps, rng):
  labels, latent, onehot = planted_lib.planted_labels(num_grasps, rng)
  n = len(labels["tool"])
  out = {}
  for sensor in SENSORS:
    h = np.c_[np.roll(onehot, SHIFT[sensor], axis=1), latent] + 0.3 * rng.normal(size=(n, 6))
    out[sensor] = {"h": h.astype(np.float32), "z": (h * Z_SCALE).astype(np.float32), **labels}
  return out


def _features(sensors=SENSORS):
  rng = np.random.default_rng(1)
  train, test = _split(60, rng), _split(30, rng)
  splits = {"train": train, "unseen_grasps_test": test, "unseen_tools_val": train,
            "unseen_tools_test": test}
  return {split: {s: f[s] for s in sensors} for split, f in splits.items()}


def _evals():
  heads = dict(probe_learning_rate=1e-2, probe_epochs=30, pose_epochs=5, gallery_size=1000)
  evals = common.evals_config(**heads)
  with evals.unlocked():
    evals.sensor_pairs = common.sensor_pairs_config(**heads, k=evals.alignment.k)
  return registry.select(evals, EVALS)


@pytest.fixture(scope="module")
def three():
  """The evaluation of three sensors, counting the computations it makes."""
  calls = collections.Counter()
  with pytest.MonkeyPatch.context() as patch:
    for module, name in ((probes, "fit_linear_probe"), (probes, "fit_pose_per_finger"),
                         (retrieval, "cross_sensor_retrieval"), (alignment, "pair_alignment")):
      def counted(*args, _fn=getattr(module, name), _name=name, **kwargs):
        calls[_name] += 1
        return _fn(*args, **kwargs)
      patch.setattr(module, name, counted)
    results = registry.evaluate_features(_features(), _evals())
  return results, calls


@pytest.fixture(scope="module")
def two():
  return registry.evaluate_features(_features(("bubble", "gelslim")), _evals())


def _unit(x):
  x = np.asarray(x, np.float64)
  return x / np.linalg.norm(x, axis=1, keepdims=True)


def _knn_reference(query, query_tool, ref, ref_tool, k):
  """Majority tool of the k most cosine-similar rows; a tie to the nearest tied tool."""
  sim = _unit(query) @ _unit(ref).T
  right = []
  for i, row in enumerate(sim):
    labels = ref_tool[np.argsort(-row, kind="stable")[:k]].tolist()
    counts = collections.Counter(labels)
    vote = next(t for t in labels if counts[t] == max(counts.values()))
    right.append(vote == query_tool[i])
  return np.mean(right)


def _r_at(query, gallery, k):
  """Share of rows whose partner is among the k most similar gallery rows (ties: worst)."""
  sim = _unit(query) @ _unit(gallery).T
  return np.mean(np.sum(sim >= np.diag(sim)[:, None], axis=1) <= k)


def test_every_direction_against_numpy(three):
  results, _ = three
  features = _features()
  for setting, (train_split, test_split) in base.SETTINGS.items():
    train, test = features[train_split], features[test_split]
    c, knn = results["classification"][setting], results["knn"][setting]
    for name, (src, dst) in DIRECTIONS.items():
      # The planted truth: a probe reads a sensor of its own one-hot place, no other.
      assert c[name]["accuracy"] == (1.0 if SHIFT[src] == SHIFT[dst] else 0.0), (setting, name)
      want = _knn_reference(test[dst]["h"], test[dst]["tool"], train[src]["h"],
                            train[src]["tool"], 10)
      assert knn[name] == pytest.approx(want), (setting, name)
      assert results["pose"][setting][name]["num_test"] == len(test[dst]["tool"])
    report = results["alignment"][setting]["z"]
    for name in ACROSS:
      q, g = DIRECTIONS[name]
      for k in (1, 5):
        assert report["retrieval"][name][f"R@{k}"] == pytest.approx(
            _r_at(test[q]["z"], test[g]["z"], k)), (setting, name, k)
    # The pairs beside the report's own (Bubble-GelSlim), by initials.
    assert set(report["pairs"]) == {"B-D", "G-D"}
    for label, (a, b) in {"B-D": ("bubble", "digit"), "G-D": ("gelslim", "digit")}.items():
      x, y = _unit(test[a]["z"]), _unit(test[b]["z"])
      assert report["pairs"][label]["alignment"] == pytest.approx(np.mean(np.sum((x - y) ** 2, 1)))
      assert report["pairs"][label]["modality_gap"] == pytest.approx(
          np.linalg.norm(x.mean(0) - y.mean(0)))
  found = results["retrieval"]["z"]
  test = features["unseen_grasps_test"]
  assert set(found) == {"gallery_size", "num_galleries", "chance_R@1", *ACROSS}
  for name in ACROSS:
    q, g = DIRECTIONS[name]
    assert found[name]["R@1"] == pytest.approx(_r_at(test[q]["z"], test[g]["z"], 1)), name
    # Partners: each query's nearest frame of the other sensor, written out.
    nearest = np.argmax(_unit(test[q]["z"]) @ _unit(test[g]["z"]).T, axis=1)
    same_tool = test[q]["tool"] == test[g]["tool"][nearest]
    assert results["partners"][name]["same_tool"] == pytest.approx(same_tool.mean()), name
    assert results["partners"][name]["same_grasp"] == pytest.approx(
        (same_tool & (test[q]["grasp_id"] == test[g]["grasp_id"][nearest])).mean()), name


def test_pooled_figures_are_the_bubble_and_the_gelslim(three, two):
  """within / across and the summaries pool the Touch2Touch pair, so a three-sensor run's
  figures are those of the same features' two-sensor run (the sensor-count study
  compares them): across is 1 here, where all six across directions would give 1/3."""
  results, _ = three
  for setting in base.SETTINGS:
    c = results["classification"][setting]
    assert (c["within"], c["across"]) == (1.0, 1.0)
    assert results["pose"][setting]["across"]["num_test"] == 2 * c["B->G"]["num_test"]
  flat, flat_two = registry.summarise(results), registry.summarise(two)
  assert {k: v for k, v in flat.items() if not k.startswith("sensor_pairs/")} == {
      k: v for k, v in flat_two.items() if not k.startswith("sensor_pairs/")}


def test_sensor_pairs_writes_what_the_evaluators_computed_once(three):
  results, calls = three
  # Per setting, one probe and one set of pose heads per training sensor; retrieval of
  # each pair per split and key; pair_alignment of each pair per test split and key.
  assert calls == {"fit_linear_probe": 2 * 3, "fit_pose_per_finger": 2 * 3,
                   "cross_sensor_retrieval": 2 * 2 * 3, "pair_alignment": 2 * 2 * 3}
  for setting in base.SETTINGS:
    pairs = results["sensor_pairs"][setting]
    assert pairs["sensors"] == list(SENSORS)
    acc, r1 = pairs["classification"], pairs["retrieval"]
    mixing = pairs["alignment"]["sensor_mixing"]
    report = results["alignment"][setting]["z"]
    for name, (src, dst) in DIRECTIONS.items():
      i, j = SENSORS.index(src), SENSORS.index(dst)
      c = results["classification"][setting][name]
      assert (acc["value"][i][j], acc["ci95"][i][j]) == (c["accuracy"], c["ci95"]), name
      if i != j:
        assert r1["value"][i][j] == report["retrieval"][name]["R@1"], name
    assert mixing["value"][0][1] == report["sensor_mixing"]["normalised"]
    assert mixing["value"][0][2] == report["pairs"]["B-D"]["sensor_mixing"]["normalised"]


def test_two_sensors_keep_their_keys(two):
  """results.json's keys for the paper's two sensors, written out as they have always been."""
  for setting in base.SETTINGS:
    assert list(two["classification"][setting]) == [
        "B->B", "B->G", "G->G", "G->B", "within", "within_ci95", "across", "across_ci95",
        "num_classes", "chance_uniform", "test_classes", "chance_present", "chance_majority",
        "classes"]
    assert list(two["pose"][setting]) == ["B->B", "B->G", "G->G", "G->B", "within", "across"]
    assert list(two["knn"][setting]) == ["B->B", "G->G", "B->G", "G->B", "within", "across",
                                         "k", "feature"]
    for key in ("h", "z"):
      report = two["alignment"][setting][key]
      assert list(report) == ["key", "num_pairs", "num_pairs_subsample", "retrieval",
                              "alignment", "uniformity", "modality_gap", "sensor_mixing",
                              "tool_purity"]
      assert list(report["retrieval"]) == ["gallery_size", "num_galleries", "B->G", "G->B"]
      assert list(report["uniformity"]) == ["pooled", "bubble", "gelslim"]
      assert list(report["tool_purity"]) == ["pooled", "bubble", "gelslim", "across", "B->G",
                                             "G->B", "majority", "k", "same_grasp_excluded"]
  assert list(two["retrieval"]["z"]) == ["gallery_size", "num_galleries", "B->G", "G->B",
                                         "chance_R@1"]
  assert list(two["partners"]) == ["split", "key", "B->G", "G->B", "chance"]
  flat = registry.summarise(two)
  assert {k for k in flat if not k.startswith("sensor_pairs/")} == {
      f"{s}/{m}" for s in base.SETTINGS
      for m in ("within", "within_ci_low", "within_ci_high", "across", "across_ci_low",
                "across_ci_high", "chance", "knn_within", "knn_across", "retrieval_R@1",
                "gallery_size", "mixing_z", "mixing_h", "tool_purity_h", "tool_purity_z",
                "alignment_z", "modality_gap_z")} | {
      "retrieval/h_R@1", "retrieval/z_R@1"} | {
      f"partners/{p}{k}" for p in ("", "chance_") for k in ("same_grasp", "same_tool",
                                                            "near_pose", "near_pose_other_tool")}
  # The summary's mean over B->G and G->B, written out.
  r = two["retrieval"]["z"]
  assert flat["retrieval/z_R@1"] == 100 * 0.5 * (r["B->G"]["R@1"] + r["G->B"]["R@1"])


def test_a_pair_without_the_bubble_is_evaluated():
  """Any two sensors: the GelSlim and the DIGIT pool their own directions."""
  features = _features(("gelslim", "digit"))
  evals = registry.select(_evals(), ("knn", "retrieval", "partners"))
  results = registry.evaluate_features(features, evals)
  knn = results["knn"]["unseen_grasps"]
  assert list(knn)[:4] == ["G->G", "D->D", "G->D", "D->G"]
  assert knn["across"] == pytest.approx((knn["G->D"] + knn["D->G"]) / 2)
  flat = registry.summarise(results)
  r = results["retrieval"]["h"]
  assert flat["retrieval/h_R@1"] == pytest.approx(50 * (r["G->D"]["R@1"] + r["D->G"]["R@1"]))
