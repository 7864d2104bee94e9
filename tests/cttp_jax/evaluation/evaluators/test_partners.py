"""The partners evaluator against a written-out loop."""

from __future__ import annotations

import ml_collections
import numpy as np

from cttp_jax.configs import common
from cttp_jax.evaluation.evaluators import partners


def _feats(rng, n):
  rows = {"tool": rng.integers(0, 3, n), "grasp_id": rng.integers(0, 4, n),
          "pose": np.stack([rng.choice([-5.0, 0.0, 5.0], n), rng.choice([-5.0, 0.0, 5.0], n),
                            rng.choice([-3.0, 0.0, 3.0, 6.0], n)], axis=1)}
  return {"bubble": dict(rows, z=rng.normal(size=(n, 4))),
          "gelslim": dict(rows, z=rng.normal(size=(n, 4)))}


def _loop_reference(src, dst, tol_mm, tol_deg):
  counts = dict.fromkeys(partners.KINDS, 0)
  n = len(src["z"])
  for i in range(n):
    best, best_sim = None, -np.inf
    for j in range(n):
      a, b = src["z"][i], dst["z"][j]
      sim = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
      if sim > best_sim:
        best, best_sim = j, sim
    same_tool = src["tool"][i] == dst["tool"][best]
    d = np.abs(src["pose"][i] - dst["pose"][best])
    near = d[0] <= tol_mm and d[1] <= tol_mm and d[2] <= tol_deg
    counts["same_tool"] += same_tool
    counts["same_grasp"] += same_tool and src["grasp_id"][i] == dst["grasp_id"][best]
    counts["near_pose"] += near
    counts["near_pose_other_tool"] += near and not same_tool
  return {k: v / n for k, v in counts.items()}


def test_shares_match_a_loop_and_chance_is_the_all_pairs_mean():
  feats = _feats(np.random.default_rng(0), 40)
  config = ml_collections.ConfigDict({"split": "s", "key": "z", "pose_tolerance_mm": 5.0,
                                      "pose_tolerance_deg": 3.0})
  out = partners.evaluate({"s": feats}, config, None)["partners"]
  for direction, (src, dst) in {"B->G": ("bubble", "gelslim"), "G->B": ("gelslim", "bubble")}.items():
    expected = _loop_reference(feats[src], feats[dst], 5.0, 3.0)
    for kind in partners.KINDS:
      assert out[direction][kind] == expected[kind], (direction, kind)
  b, g = feats["bubble"], feats["gelslim"]
  same_tool = b["tool"][:, None] == g["tool"][None, :]
  assert np.isclose(out["chance"]["same_tool"], same_tool.mean())
  near = np.all(np.abs(b["pose"][:, None] - g["pose"][None]) <= [5.0, 5.0, 3.0], axis=-1)
  assert np.isclose(out["chance"]["near_pose_other_tool"], (near & ~same_tool).mean())


def test_identical_embeddings_find_their_partner():
  feats = _feats(np.random.default_rng(1), 30)
  feats["gelslim"]["z"] = feats["bubble"]["z"].copy()
  config = common.evals_config().partners
  config.split = "s"
  summary = partners.summarise(partners.evaluate({"s": feats}, config, None))
  assert summary["partners/same_grasp"] == 100.0 and summary["partners/near_pose"] == 100.0
