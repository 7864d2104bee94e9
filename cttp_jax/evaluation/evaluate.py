"""The paper's evaluation of one encoder, from its cached features.

  * Tool classification with a linear probe: unseen grasps (train -> test,
    9 tools) and unseen tools (val -> test, 3 tools), within and across sensors.
  * In-hand pose with per-finger MLP heads, same settings.
  * Alignment metrics (retrieval, alignment/uniformity, modality gap, sensor
    mixing, tool purity) on the test splits, on h and z.
  * The offline insertion proxy (Bubble-trained heads run on GelSlim).
  * t-SNE of seen and unseen tools' test embeddings.
"""

from __future__ import annotations

import json
import os
from typing import Any, Mapping

import ml_collections

from cttp_jax.configs import common
from cttp_jax.data import dataset as dataset_lib
from cttp_jax import io_util
from cttp_jax.evaluation import features as features_lib
from cttp_jax.evaluation import insertion
from cttp_jax.evaluation import metrics
from cttp_jax.evaluation import probes
from cttp_jax.evaluation import tables
from cttp_jax.evaluation import tsne

# setting -> (probe training split, test split)
SETTINGS = {"unseen_grasps": ("train", "unseen_grasps_test"),
            "unseen_tools": ("unseen_tools_val", "unseen_tools_test")}
SPLITS = ("train", "unseen_grasps_test", "unseen_tools_val", "unseen_tools_test")


def default_eval_config() -> ml_collections.ConfigDict:
  return common.eval_config()


def evaluate_features(feats: Mapping[str, Mapping], config: ml_collections.ConfigDict
                      ) -> dict[str, Any]:
  """All figures from {split: {sensor: feats}}; JSON-serialisable."""
  key = config.feature
  probe_kw = dict(config.probe, seed=config.seed)
  pose_kw = dict(config.pose, seed=config.seed)
  results: dict[str, Any] = {"feature": key, "classification": {}, "pose": {}, "alignment": {}}
  for setting, (train_split, test_split) in SETTINGS.items():
    train, test = feats[train_split], feats[test_split]
    args = (train["bubble"], train["gelslim"], test["bubble"], test["gelslim"])
    results["classification"][setting] = probes.cross_sensor_classification(
        *args, key=key, **probe_kw)
    results["pose"][setting] = probes.cross_sensor_pose(*args, key=key, **pose_kw)
    results["alignment"][setting] = {
        k: metrics.alignment_report(test["bubble"], test["gelslim"], k,
                                    gallery_size=config.gallery_size, k_mixing=config.knn_k,
                                    k_tool=config.knn_k, seed=config.seed)
        for k in ("h", "z")}
  ins = config.insertion
  results["insertion_proxy"] = insertion.insertion_proxy(
      feats["unseen_tools_val"]["bubble"], feats["unseen_tools_test"]["gelslim"], key,
      num_trials=ins.num_trials, theta_tol_deg=ins.theta_tol_deg, yz_tol_mm=ins.yz_tol_mm,
      seed=config.seed, probe_kw=probe_kw, pose_kw=pose_kw)
  return results


def tsne_features(feats: Mapping[str, Mapping]) -> dict:
  """Seen and unseen tools' test embeddings together, as in the paper's figure."""
  return features_lib.concat_features([feats["unseen_grasps_test"], feats["unseen_tools_test"]])


def write_report(results_by_method: Mapping[str, Mapping[str, Any]], out_dir: str) -> dict[str, str]:
  """results.json plus paper-format tables (Markdown and LaTeX) in `out_dir`."""
  os.makedirs(out_dir, exist_ok=True)
  io_util.write_json_atomic(os.path.join(out_dir, "results.json"), dict(results_by_method))
  written = tables.all_tables({m: r["classification"] for m, r in results_by_method.items()},
                              {m: r["pose"] for m, r in results_by_method.items()}, paper=True)
  paths = {}
  for name, text in written.items():
    path = os.path.join(out_dir, name)
    with open(path, "w") as f:
      f.write(text)
    paths[name] = path
  return paths


def evaluate_encoder(encoder: features_lib.Encoder, ds: dataset_lib.PairedDataset, out_dir: str,
                     config: ml_collections.ConfigDict | None = None, *, name: str = "CTTP",
                     refresh: bool = False, plots: bool = True) -> dict[str, Any]:
  """Features (cached in out_dir/features), figures, t-SNE PNG; returns results."""
  config = config or default_eval_config()
  feats = features_lib.all_features(encoder, ds, SPLITS, os.path.join(out_dir, "features"),
                                    refresh=refresh, batch_size=config.batch_size)
  results = evaluate_features(feats, config)
  results["encoder"] = encoder.identity()
  if plots:
    path = os.path.join(out_dir, f"tsne_{name.lower().replace(' ', '_')}.png")
    both = tsne_features(feats)
    results["tsne_png"] = tsne.plot_tsne(both["bubble"], both["gelslim"], path,
                                         key=config.feature, tool_names=ds.tool_names,
                                         title=f"{name}: t-SNE of {config.feature}",
                                         max_points=config.tsne_max_points, seed=config.seed)
  return results


def summary_line(results: Mapping[str, Any]) -> str:
  c = results["classification"]
  r = results["alignment"]["unseen_grasps"]["z"]["retrieval"]
  return (f"classification unseen grasps within {100 * c['unseen_grasps']['within']:.1f}% / "
          f"across {100 * c['unseen_grasps']['across']:.1f}% (chance "
          f"{100 * c['unseen_grasps']['chance_uniform']:.1f}%); unseen tools within "
          f"{100 * c['unseen_tools']['within']:.1f}% / across {100 * c['unseen_tools']['across']:.1f}%"
          f"; retrieval z B->G R@1 {100 * r['B->G']['R@1']:.1f}% (gallery {r['gallery_size']}, "
          f"chance {100 / r['gallery_size']:.1f}%)")


def load_results(out_dir: str) -> dict:
  with open(os.path.join(out_dir, "results.json")) as f:
    return json.load(f)
