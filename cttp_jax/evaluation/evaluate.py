"""The paper's evaluation of one encoder: the evaluators of a run's config.evals
(cttp_jax/evaluation/registry.py), results.json and the paper-format tables.

The default config.evals (cttp_jax/configs/common.py) measures:
  * tool classification with a linear probe: unseen grasps (train -> test,
    9 tools) and unseen tools (val -> test, 3 tools), within and across sensors;
  * the same with kNN instead of a probe;
  * in-hand pose with per-finger MLP heads, same settings;
  * alignment metrics (retrieval, alignment/uniformity, modality gap, sensor
    mixing, tool purity) on the test splits, on h and z;
  * the offline insertion proxy (Bubble-trained heads run on GelSlim);
  * t-SNE of seen and unseen tools' test embeddings;
  * cross-sensor retrieval on one split (cttp-train's end-of-training check).
"""

from __future__ import annotations

import json
import os
from typing import Any, Iterable, Mapping

import ml_collections

from cttp_jax import inference
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.evaluation import bn_stats as bn_stats_lib
from cttp_jax.evaluation import features as features_lib
from cttp_jax.evaluation import registry
from cttp_jax.evaluation import tables
from cttp_jax.evaluation.evaluators import base
from cttp_jax.rundir import io_util
from cttp_jax.rundir import provenance


def evaluate_encoder(encoder: features_lib.Encoder, ds: dataset_lib.PairedDataset, out_dir: str,
                     evals: ml_collections.ConfigDict, *, batch_size: int = 128,
                     name: str = "CTTP", refresh: bool = False,
                     heldout: str = "test") -> dict[str, Any]:
  """The evaluators of `evals`, features cached in out_dir/features; returns results,
  with what they were computed from: results['encoder'] (the encoder's identity) and
  results['inputs'] (the dataset's directory, name, version and fingerprint; the step;
  the held-out data, `heldout`: 'test', or 'val' to choose settings on, base.HELDOUT)."""
  results = registry.run_evals(encoder, ds, evals, batch_size=batch_size,
                               cache_dir=os.path.join(out_dir, "features"), refresh=refresh,
                               out_dir=out_dir, name=name, split_map=heldout_splits(heldout))
  results["encoder"] = encoder.identity()
  results["code"] = provenance.code_identity()  # The code that computed these figures.
  results["inputs"] = {"dataset": ds.record(), "checkpoint_step": results["encoder"].get("step"),
                       "heldout": heldout}
  return results


def heldout_splits(heldout: str) -> dict[str, str]:
  """registry.run_evals' split_map of a held-out set: 'test' (final figures) or 'val'."""
  if heldout not in base.HELDOUT:
    raise ValueError(f"held-out data must be one of {', '.join(base.HELDOUT)}, got {heldout!r}")
  return dict(base.HELDOUT[heldout])


def evaluate_checkpoint(workdir: str, config: ml_collections.ConfigDict, names: Iterable[str],
                        step: int | None = None) -> dict[str, Any]:
  """The evaluators `names` of config.evals on run `workdir` at `step` (default: its
  latest checkpoint), on config.data.dir's features kept in memory; results and step."""
  encoder = inference.load_run(workdir, step)
  ds = dataset_lib.open_dataset(config.data.dir)
  evals = registry.select(config.evals, names)
  results = registry.run_evals(encoder, ds, evals, batch_size=config.eval_batch_size)
  return {"step": encoder.step, **results}


def variant_name(name: str, mode: str, native: str) -> str:
  """The results.json key of a method evaluated under BatchNorm statistics `mode`: its
  name for the statistics it has (`native`), `name (mode BN)` for another mode."""
  return name if mode == native else f"{name} ({mode} BN)"


def evaluate_bn_modes(encoder: features_lib.Encoder, ds: dataset_lib.PairedDataset, out_dir: str,
                      evals: ml_collections.ConfigDict, modes, *, batch_size: int = 128,
                      name: str = "CTTP", other_mode_evals: Iterable[str] | None = None,
                      refresh: bool = False, heldout: str = "test") -> dict[str, dict[str, Any]]:
  """`encoder` under its own BatchNorm statistics and each other mode of `modes`
  (evaluation/bn_stats.py) that applies to it: {variant_name(...): results},
  each with 'method' and 'bn_stats', the encoder's own mode first. That one is
  evaluated as loaded, in out_dir (its features cache is the notebook's); every
  other mode in out_dir/bn_<mode>, with only the evaluators `other_mode_evals`
  (default: all of `evals`). `heldout`: as evaluate_encoder's.
  """
  native = bn_stats_lib.bn_stats_mode(encoder)
  applicable = bn_stats_lib.available_modes(encoder)
  out = {}
  for mode in [native] + [m for m in modes if m in applicable and m != native]:
    if mode == native:
      variant, where, mode_evals = encoder, out_dir, evals
    else:
      variant = bn_stats_lib.with_bn_stats(encoder, mode, ds, batch_size=batch_size)
      where = os.path.join(out_dir, f"bn_{mode}")
      mode_evals = registry.select(evals, other_mode_evals) if other_mode_evals else evals
    key = variant_name(name, mode, native)
    results = evaluate_encoder(variant, ds, where, mode_evals, batch_size=batch_size, name=key,
                               refresh=refresh, heldout=heldout)
    out[key] = dict(results, method=name, bn_stats=mode)
  return out


def for_table(results: Mapping[str, Any], part: str) -> dict[str, Any]:
  """results[part] with the method's name and BatchNorm mode, where it has them."""
  return {**results[part], **{k: results[k] for k in ("method", "bn_stats") if k in results}}


def write_report(results_by_method: Mapping[str, Mapping[str, Any]], out_dir: str) -> dict[str, str]:
  """results.json plus paper-format tables (Markdown and LaTeX) of the results that have them."""
  os.makedirs(out_dir, exist_ok=True)
  io_util.write_json_atomic(os.path.join(out_dir, "results.json"), dict(results_by_method))
  written = tables.all_tables(
      {m: for_table(r, "classification") for m, r in results_by_method.items()
       if "classification" in r},
      {m: for_table(r, "pose") for m, r in results_by_method.items() if "pose" in r}, paper=True)
  paths = {}
  for name, text in written.items():
    paths[name] = os.path.join(out_dir, name)
    io_util.write_text_atomic(paths[name], text)
  return paths


def _chance_text(c: Mapping[str, Any]) -> str:
  """Chance over the probe's classes, and over the test split's where it lacks some."""
  text = f"chance {100 * c['chance_uniform']:.1f}%"
  if c.get("test_classes", c.get("num_classes")) != c.get("num_classes"):
    text += (f", {100 * c['chance_present']:.1f}% over the {c['test_classes']} of "
             f"{c['num_classes']} tools the test split holds")
  return text


def summary_line(results: Mapping[str, Any]) -> str:
  """One line of the headline figures among `results`."""
  parts = []
  if "classification" in results:
    c = results["classification"]
    parts.append(
        f"classification unseen grasps within {100 * c['unseen_grasps']['within']:.1f}% / "
        f"across {100 * c['unseen_grasps']['across']:.1f}% ({_chance_text(c['unseen_grasps'])}); "
        f"unseen tools within {100 * c['unseen_tools']['within']:.1f}% / across "
        f"{100 * c['unseen_tools']['across']:.1f}%")
  if "alignment" in results:
    r = results["alignment"]["unseen_grasps"]["z"]["retrieval"]
    first = base.pooled_labels(r)[0]  # B->G: the headline pair's first direction.
    parts.append(f"retrieval z {first} R@1 {100 * r[first]['R@1']:.1f}% (gallery "
                 f"{r['gallery_size']}, chance {100 / r['gallery_size']:.1f}%)")
  elif isinstance((results.get("retrieval") or {}).get("z"), Mapping):
    r = results["retrieval"]["z"]
    directions = ", ".join(f"{d} R@1 {100 * v['R@1']:.1f}%" for d, v in r.items()
                           if isinstance(v, Mapping) and "R@1" in v)
    parts.append(f"retrieval z {directions} (gallery {r['gallery_size']}, chance "
                 f"{100 / r['gallery_size']:.1f}%)")
  if "knn" in results and "classification" not in results:
    k = results["knn"]
    parts.append("k-NN tool accuracy " + ", ".join(
        f"{split.replace('_', ' ')} within {100 * k[split]['within']:.1f}% / across "
        f"{100 * k[split]['across']:.1f}%" for split in ("unseen_grasps", "unseen_tools")
        if isinstance(k.get(split), Mapping)))
  # The evaluators without a headline here: named, their figures are in results.json.
  computed = {e.RESULT_KEY for e in registry.EVALUATORS.values()} & set(results)
  others = sorted(computed - {"classification", "alignment", "retrieval", "knn", "tsne_png"})
  if others and parts:
    parts.append(f"also {', '.join(others)} (results.json)")
  return "; ".join(parts) or f"computed {', '.join(others) or 'nothing'} (results.json)"


def load_results(out_dir: str) -> dict:
  with open(os.path.join(out_dir, "results.json")) as f:
    return json.load(f)
