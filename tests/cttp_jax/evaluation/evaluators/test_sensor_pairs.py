"""The K-sensor pair matrices (evaluators/sensor_pairs.py, pair_matrix.py) on planted features.

Bubble and GelSlim features are the tool's one-hot plus a pose latent plus a
little noise; DIGIT features are pure noise. So probes trained on Bubble or
GelSlim read the other's tool, and every probe is at chance on DIGIT. In the GelSlim
test rows of some tool-8 grasps, the one-hot sits at tool 3's place: which
test rows every clean probe gets wrong is known, and with it each cell's
accuracy and interval.
"""

import os

import ml_collections
import numpy as np
import pytest

from cttp_jax.configs import common
from cttp_jax.evaluation import pair_matrix, probes, registry, tsne
from cttp_jax.evaluation.evaluators import alignment, base, linear_probe, retrieval, sensor_pairs
from cttp_jax.evaluation.evaluators import pose as pose_eval
from tests.cttp_jax.evaluation.evaluators import planted as planted_lib


# The paper's four directions, written out (not the code's own list).
DIRECTIONS = {"B->B": ("bubble", "bubble"), "G->G": ("gelslim", "gelslim"),
              "B->G": ("bubble", "gelslim"), "G->B": ("gelslim", "bubble")}


def _two_sensors(fn, train_b, train_g, test_b, test_g, **kw):
  """fn (probes.*_directions) on the paper's two sensors."""
  return fn({"bubble": train_b, "gelslim": train_g}, {"bubble": test_b, "gelslim": test_g}, **kw)

SENSORS = ("bubble", "gelslim", "digit")
BOOT = 200  # Resamples: the evaluator's default is 1000; the numpy check uses the same.


def _split(num_grasps, rng, displaced_grasps=0):
  """{sensor: feats}: two fingers per grasp, tools balanced; GelSlim's first
  `displaced_grasps` tool-8 grasps carry tool 3's one-hot."""
  labels, latent, onehot = planted_lib.planted_labels(num_grasps, rng)
  tool, grasp_id, n = labels["tool"], labels["grasp_id"], len(labels["tool"])
  shown = onehot.copy()
  bad = (tool == 8) & (grasp_id < 3 * displaced_grasps)
  shown[bad] = 4.0 * (planted_lib.TOOLS == 3)
  out = {}
  for sensor, planted in (("bubble", onehot), ("gelslim", shown), ("digit", None)):
    h = (rng.normal(size=(n, 6)) if planted is None else
         np.c_[planted, latent] + 0.1 * rng.normal(size=(n, 6))).astype(np.float32)
    out[sensor] = {"h": h, "z": h, **labels}
  return out, bad


@pytest.fixture(scope="module")
def planted():
  rng = np.random.default_rng(1)
  train, _ = _split(60, rng)
  test, bad = _split(30, rng, displaced_grasps=4)
  features = {"train": train, "unseen_grasps_test": test, "unseen_tools_val": train,
              "unseen_tools_test": test}
  return features, bad


def _config(**overrides):
  c = common.sensor_pairs_config(probe_learning_rate=1e-2, probe_epochs=30, pose_epochs=5,
                                 gallery_size=1000, k=5)
  c["pose"]["batch_size"] = 64
  c.update(overrides)
  return ml_collections.ConfigDict(c)


@pytest.fixture(scope="module")
def three(planted, tmp_path_factory):
  features, _ = planted
  out_dir = str(tmp_path_factory.mktemp("pairs"))
  config = _config()
  results = sensor_pairs.evaluate(features, config, base.Context(name="Planted", out_dir=out_dir))
  return results, out_dir


def _numpy_interval(values, tool, grasp_id, num_samples, seed):
  """The grasp bootstrap written out: draw grasps, weight rows by their draws."""
  keys = sorted(set(zip(tool.tolist(), grasp_id.tolist())))
  code = np.array([keys.index(k) for k in zip(tool.tolist(), grasp_id.tolist())])
  draws = np.random.default_rng(seed).integers(len(keys), size=(num_samples, len(keys)))
  stats = []
  for row in draws:
    weight = np.bincount(row, minlength=len(keys))[code]
    stats.append(np.sum(weight * values) / np.sum(weight))
  return list(np.percentile(stats, [2.5, 97.5]))


def test_planted_accuracies_and_one_cell_by_numpy(planted, three):
  features, bad = planted
  report = three[0]["sensor_pairs"]["unseen_grasps"]
  m = report["classification"]
  assert report["sensors"] == list(SENSORS) == m["rows"] == m["cols"]
  acc = {(r, c): m["value"][i][j] for i, r in enumerate(m["rows"]) for j, c in enumerate(m["cols"])}
  for src in ("bubble", "gelslim"):
    assert acc[src, "bubble"] == 1.0
    assert acc[src, "gelslim"] == pytest.approx(1 - bad.mean())  # The displaced rows fail.
  for src in SENSORS:  # Noise test features: chance, whatever the probe learnt.
    assert abs(acc[src, "digit"] - 1 / 3) < 0.2, src
  assert m["chance_uniform"] == pytest.approx(1 / 3) and m["num_classes"] == 3
  # Bubble -> GelSlim with its interval, recomputed from the known correct rows.
  test = features["unseen_grasps_test"]["gelslim"]
  found = linear_probe.pairwise_classification(
      {"bubble": features["train"]["bubble"]}, {"gelslim": test}, learning_rate=1e-2, epochs=30,
      bootstrap_samples=BOOT, seed=0)["pairs"]["bubble", "gelslim"]
  np.testing.assert_allclose(found["ci95"], _numpy_interval((~bad).astype(float), test["tool"],
                                                            test["grasp_id"], BOOT, 0))
  assert m["ci95"][0][1][0] < acc["bubble", "gelslim"] < m["ci95"][0][1][1]
  assert m["ci95"][0][0] == [1.0, 1.0]


def test_retrieval_alignment_and_pose_cells_by_numpy(planted, three):
  features, _ = planted
  report = three[0]["sensor_pairs"]["unseen_tools"]
  test = features["unseen_tools_test"]
  unit = lambda x: x / np.linalg.norm(x, axis=1, keepdims=True)
  r = report["retrieval"]
  for i, q in enumerate(SENSORS):
    for j, g in enumerate(SENSORS):
      if i == j:
        assert r["value"][i][j] is None
        continue
      sim = unit(test[q]["z"].astype(np.float64)) @ unit(test[g]["z"].astype(np.float64)).T
      r1 = np.mean(np.sum(sim >= np.diag(sim)[:, None], axis=1) == 1)  # Pessimistic ties.
      assert r["value"][i][j] == pytest.approx(r1), (q, g)
  assert r["value"][0][1] > 0.7 and r["value"][2][0] < 0.2 and r["gallery_size"] == 60
  a = report["alignment"]
  x, y = unit(test["bubble"]["z"].astype(np.float64)), unit(test["digit"]["z"].astype(np.float64))
  assert a["alignment"]["value"][0][2] == pytest.approx(np.mean(np.sum((x - y) ** 2, 1)))
  assert a["alignment"]["value"][2][0] == a["alignment"]["value"][0][2]
  assert a["modality_gap"]["value"][0][2] == pytest.approx(np.linalg.norm(x.mean(0) - y.mean(0)))
  assert a["sensor_mixing"]["value"][1][1] is None
  # Pose: the same heads, refitted (deterministic given the seed), give the errors.
  heads = probes.fit_pose_per_finger(features["unseen_tools_val"]["gelslim"], seed=0,
                                     learning_rate=1e-3, epochs=5, batch_size=64)
  err = np.abs(probes.predict_pose_per_finger(heads, test["digit"]) - test["digit"]["pose"])
  for k, axis in enumerate(("y_mm", "z_mm", "theta_deg")):
    assert report["pose"][axis]["value"][1][2] == pytest.approx(err[:, k].mean(), rel=1e-5)
    lo, hi = report["pose"][axis]["ci95"][1][2]
    assert lo <= report["pose"][axis]["value"][1][2] <= hi


def test_summary_and_files(three):
  results, out_dir = three
  registry.check({"sensor_pairs": _config()})  # The config builder gives exactly its FIELDS.
  flat = sensor_pairs.summarise(results)
  assert registry.summarise(results) == flat
  assert flat["sensor_pairs/unseen_grasps/acc/bubble->bubble"] == 100.0
  assert "sensor_pairs/unseen_tools/R@1/digit->gelslim" in flat
  assert "sensor_pairs/unseen_tools/R@1/digit->digit" not in flat
  assert "sensor_pairs/unseen_grasps/alignment/bubble-digit" in flat
  assert "sensor_pairs/unseen_grasps/alignment/digit-bubble" not in flat
  assert "sensor_pairs/unseen_grasps/pose_mae_theta_deg/digit->bubble" in flat
  for setting in base.SETTINGS:
    assert os.path.getsize(os.path.join(out_dir, f"sensor_pairs_{setting}.png")) > 10_000
    table = open(os.path.join(out_dir, f"sensor_pairs_{setting}.md")).read()
    assert "| train \\ test | Soft Bubble | GelSlim | DIGIT |" in table
    assert "| **Soft Bubble** | 100.0 [100.0, 100.0] |" in table
    assert "n/a" in table  # Retrieval of a sensor with itself.


def test_two_sensors_match_the_two_sensor_evaluators(planted):
  features, _ = planted
  two = {split: {s: f[s] for s in ("bubble", "gelslim")} for split, f in features.items()}
  config = _config()
  pairs = sensor_pairs.evaluate(two, config, base.Context())["sensor_pairs"]
  probe = ml_collections.ConfigDict({"feature": "h", "seed": 0, **config.probe})
  classification = linear_probe.evaluate(two, probe, base.Context())["classification"]
  aligned = alignment.evaluate(two, ml_collections.ConfigDict(
      {"gallery_size": 1000, "k": 5, "seed": 0}), base.Context())["alignment"]
  retrieved = retrieval.evaluate(two, ml_collections.ConfigDict(
      {"split": "unseen_grasps_test", "gallery_size": 1000, "seed": 0}), base.Context())
  assert retrieved["retrieval"]["z"]["B->G"]["R@1"] == pairs["unseen_grasps"]["retrieval"]["value"][0][1]
  cell = {"B->B": (0, 0), "B->G": (0, 1), "G->B": (1, 0), "G->G": (1, 1)}
  for setting in base.SETTINGS:
    m, c = pairs[setting]["classification"], classification[setting]
    for direction, (i, j) in cell.items():
      assert m["value"][i][j] == c[direction]["accuracy"], (setting, direction)
      assert m["ci95"][i][j] == c[direction]["ci95"], (setting, direction)
    z = aligned[setting]["z"]
    assert pairs[setting]["retrieval"]["value"][1][0] == z["retrieval"]["G->B"]["R@1"]
    assert pairs[setting]["alignment"]["alignment"]["value"][0][1] == z["alignment"]
    assert pairs[setting]["alignment"]["modality_gap"]["value"][0][1] == z["modality_gap"]
    assert (pairs[setting]["alignment"]["sensor_mixing"]["value"][0][1]
            == z["sensor_mixing"]["normalised"])


def test_pairwise_heads_reduce_to_cross_sensor_pose(planted):
  features, _ = planted
  train, test = features["train"], features["unseen_grasps_test"]
  kw = dict(epochs=3, batch_size=64, bootstrap_samples=50, seed=1)
  pairs = pose_eval.pairwise_pose({s: train[s] for s in ("bubble", "gelslim")},
                               {s: test[s] for s in ("bubble", "gelslim")}, **kw)["pairs"]
  two = _two_sensors(pose_eval.pose_directions, train["bubble"], train["gelslim"], test["bubble"],
                                 test["gelslim"], **kw)
  for direction, pair in DIRECTIONS.items():
    assert {k: v for k, v in pairs[pair].items() if k != "abs_error"} == two[direction]


def test_one_sensor_and_markdown_of_a_matrix():
  cells = {("bubble", "bubble"): {"accuracy": 0.5, "ci95": [0.25, 0.75]}}
  m = pair_matrix.classification_matrix(cells)
  assert pair_matrix.markdown_table(m).splitlines() == [
      "| train \\ test | Soft Bubble |", "|---|---|", "| **Soft Bubble** | 50.0 [25.0, 75.0] |"]
  r = pair_matrix.retrieval_matrix({}, ["bubble"])
  assert r["value"] == [[None]] and pair_matrix.unordered_pairs(["bubble"]) == []


def test_tsne_colours_k_sensors(planted, tmp_path):
  features, _ = planted
  test = features["unseen_grasps_test"]
  emb = tsne.embed_sensors(test, max_points=20, max_iter=250)
  assert emb["sensor"].tolist() == [0] * 20 + [1] * 20 + [2] * 20
  assert emb["sensors"] == list(SENSORS)
  path = tsne.plot_tsne_sensors(test, str(tmp_path / "tsne3.png"), max_points=20, max_iter=250)
  assert os.path.getsize(path) > 10_000
