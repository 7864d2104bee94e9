"""What a frame's nearest neighbour from the other sensor shares with it.

CTTP aligns whatever both sensors see. On one split, each Bubble frame's
nearest GelSlim frame (cosine, whole split) and the reverse (every direction
between the features' sensors) are sorted by what they share with the query:
the same grasp (its partner, or the grasp's other finger), the same tool, a
near pose (y and z within `pose_tolerance_mm`, theta within
`pose_tolerance_deg`) whatever the tool, and a near pose of another tool. A
representation aligned on contact geometry finds near-pose neighbours of other
tools; one aligned on the tool finds same-tool ones. Settings: split,
key ('h' or 'z'), pose_tolerance_mm, pose_tolerance_deg. Writes
results['partners'] = {'split', 'key', 'B->G', 'G->B', ..., 'chance'}, shares in
[0, 1]; 'chance' is what a uniformly random neighbour gives.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from cttp_jax.evaluation import metrics
from cttp_jax.evaluation.evaluators import base
from data_prep import pose as pose_lib
from data_prep import sensors as sensors_lib

RESULT_KEY = "partners"
FIELDS = ("split", "key", "pose_tolerance_mm", "pose_tolerance_deg")
KINDS = ("same_grasp", "same_tool", "near_pose", "near_pose_other_tool")


def splits(config) -> tuple[str, ...]:
  return (config.split,)


def _tolerance(config) -> np.ndarray:
  """Per pose field (pose_lib.POSE_FIELDS order), the largest difference still 'near'."""
  return np.array([config.pose_tolerance_deg if field.endswith("_deg") else config.pose_tolerance_mm
                   for field in pose_lib.POSE_FIELDS], np.float64) + 1e-6


def kind_shares(query: Mapping, gallery: Mapping, query_rows, gallery_rows, tol) -> dict[str, float]:
  """Shares of the (query_rows[i], gallery_rows[i]) pairs that are of each kind."""
  q_tool, g_tool = query["tool"][query_rows], gallery["tool"][gallery_rows]
  same_tool = q_tool == g_tool
  same_grasp = same_tool & (query["grasp_id"][query_rows] == gallery["grasp_id"][gallery_rows])
  diff = np.abs(np.asarray(query["pose"], np.float64)[query_rows]
                - np.asarray(gallery["pose"], np.float64)[gallery_rows])
  near = np.all(diff <= tol, axis=-1)
  return {"same_grasp": float(same_grasp.mean()), "same_tool": float(same_tool.mean()),
          "near_pose": float(near.mean()), "near_pose_other_tool": float((near & ~same_tool).mean())}


def evaluate(features: Mapping, config, context) -> dict[str, Any]:
  del context
  feats, tol = features[config.split], _tolerance(config)
  sensors = base.sensors_of(features, (config.split,))
  out: dict[str, Any] = {"split": config.split, "key": config.key}
  for src, dst in sensors_lib.directions(sensors)["across"]:
    match = np.argmax(metrics.cosine_similarity(feats[src][config.key], feats[dst][config.key]), axis=1)
    out[sensors_lib.direction(src, dst)] = kind_shares(feats[src], feats[dst],
                                                       np.arange(len(match)), match, tol)
  # Rows are paired, so every pair of sensors has the same labels and the same chance.
  out["chance"] = _chance(*(feats[s] for s in base.pooled_pair(sensors)), tol)
  return {RESULT_KEY: out}


def _chance(query: Mapping, gallery: Mapping, tol, chunk: int = 256) -> dict[str, float]:
  """kind_shares over every (query, gallery) pair, `chunk` queries at a time."""
  n, m = len(query["tool"]), len(gallery["tool"])
  total = dict.fromkeys(KINDS, 0.0)
  for start in range(0, n, chunk):
    rows = np.arange(start, min(start + chunk, n))
    q, g = np.repeat(rows, m), np.tile(np.arange(m), len(rows))
    for kind, share in kind_shares(query, gallery, q, g, tol).items():
      total[kind] += share * len(rows) / n
  return total


def summarise(results: Mapping[str, Any]) -> dict[str, float]:
  """Per kind, the mean share (percent) over the pooled directions (base.pooled_mean:
  B->G and G->B), and chance's."""
  r = results[RESULT_KEY]
  out = {f"partners/{kind}": 100 * base.pooled_mean(r, lambda d, kind=kind: d[kind])
         for kind in KINDS}
  out.update({f"partners/chance_{kind}": 100 * r["chance"][kind] for kind in KINDS})
  return out
