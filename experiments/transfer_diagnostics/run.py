r"""Why one set of BatchNorm statistics loses the transfer, and why unseen tools stay near
chance across sensors: diagnostics of trained runs, on validation data only.

  python -m experiments.transfer_diagnostics.run --runs RUN[,RUN...] --workdir OUT
  python -m experiments.transfer_diagnostics.run --runs /tmp/tiny_run --workdir /tmp/td  # tests

For each run (a CTTP run directory; its own dataset unless --data-dir), with the probe
settings of its config.evals.linear_probe and the validation view of every split
(evaluation/evaluators/base.py VALIDATION_SPLITS):

  layers     per BatchNorm layer, in call order, how far the two sensors' running
             statistics lie apart: the mean over channels of |mean_B - mean_G| / pooled
             std, and of |log(var_B / var_G)|;
  partial    across-sensor accuracy on unseen grasps with each sensor's own statistics in
             the first k layers and the shared set in the rest (and the reverse), for k at
             `cuts` of the layers: which layers the transfer needs per-sensor statistics in;
  standard   with the shared set, h standardised per sensor and channel on that sensor's
             train rows (an affine map per channel, label-free), and mapped by a ridge
             regression fitted on the train split's pairs (a full affine map): whether the
             shared-statistics features differ from each other by more than an affine map;
  tools      unseen tools, per direction and per tool, in both BatchNorm modes; what each
             frame's nearest other-sensor frame is (same tool, another at a near pose, other);
             and the probe trained on a quarter, a half and all of its training half;
  curves     the run's validation curves logged in training (config.train_evals, on a fixed
             subset of the validation splits, metrics.jsonl): across-sensor kNN, retrieval and
             the pair alignment on unseen grasps and unseen tools, over the steps.

WORKDIR gets transfer_results.json, transfer_report.md and (runs of one batch size)
transfer_curves.png. Nothing here reads a test split.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any, Mapping, Sequence

from flax import traverse_util
import ml_collections
import numpy as np

from cttp_jax import inference
from cttp_jax.rundir import io_util
from cttp_jax.rundir import metrics_writer
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.evaluation import bn_stats as bn_stats_lib
from cttp_jax.evaluation import features as features_lib
from cttp_jax.evaluation import probes
from cttp_jax.evaluation.evaluators import base
from cttp_jax.evaluation.evaluators import linear_probe
from cttp_jax.evaluation.evaluators import partners
from data_prep import sensors as sensors_lib
from experiments import common
from experiments import reports
from experiments.transfer_diagnostics import report as report_lib

CUTS = (0.0, 0.25, 0.5, 0.75, 1.0)  # Shares of the BatchNorm layers, in call order.
SPLITS = ("train", "unseen_grasps_val", "unseen_tools_val")
RIDGE = 1e-2  # Of the affine map's regression, relative to the mean feature variance.
TRAIN_SHARES = (0.25, 0.5, 1.0)  # Of the unseen-tools probe's training half.


def layer_gaps(net, image_shape) -> list[dict[str, Any]]:
  """Per BatchNorm layer of the first sensor's call order: the sensors' statistics gap."""
  first, second = sensors_lib.TOUCH2TOUCH
  flat = {s: traverse_util.flatten_dict(net.sensor_stats[s]) for s in (first, second)}
  out = []
  for path in bn_stats_lib.layer_paths(net, first, image_shape):
    mb, mg = (np.asarray(flat[s][path + ("mean",)], np.float64) for s in (first, second))
    vb, vg = (np.maximum(np.asarray(flat[s][path + ("var",)], np.float64), 1e-12)
              for s in (first, second))
    out.append({"layer": "/".join(path), "mean_gap": float(np.mean(np.abs(mb - mg) / np.sqrt((vb + vg) / 2))),
                "log_var_ratio": float(np.mean(np.abs(np.log(vb / vg))))})
  return out


def mixed_stats(net, image_shape, own: set) -> dict[str, Any]:
  """sensor -> its own running statistics in the layers `own` (paths), the shared set
  (bn_stats.shared_stats) in every other layer."""
  shared = {s: traverse_util.flatten_dict(v) for s, v in
            bn_stats_lib.shared_stats(net, image_shape).items()}
  mine = {s: traverse_util.flatten_dict(v) for s, v in net.sensor_stats.items()}
  return {s: traverse_util.unflatten_dict({k: (mine[s][k] if k[:-1] in own else v)
                                           for k, v in shared[s].items()}) for s in shared}


def embed_splits(encoder, ds, batch_size: int) -> dict[str, dict]:
  """{split: {sensor: feats}} of the validation splits (and train)."""
  return {split: features_lib.compute_features(encoder, ds, split, batch_size) for split in SPLITS}


def validation_view(found: Mapping[str, Mapping]) -> dict[str, dict]:
  """The evaluators' split names over validation data (base.VALIDATION_SPLITS)."""
  names = ("train",) + tuple(base.VALIDATION_SPLITS)
  return {n: features_lib.view(found, base.VALIDATION_SPLITS.get(n, n)) for n in names}


def probe_figures(view: Mapping[str, Mapping], settings) -> dict[str, float]:
  """The linear probe's flat figures (percent) on a validation view."""
  return linear_probe.summarise(linear_probe.evaluate(view, settings, base.Context()))


def standardised(view: Mapping[str, Mapping], key: str) -> dict[str, dict]:
  """Every split's `key` z-scored per sensor and channel with that sensor's train rows."""
  stats = {s: (np.mean(f[key], 0), np.std(f[key], 0) + 1e-6) for s, f in view["train"].items()}
  return {split: {s: dict(f, **{key: (f[key] - stats[s][0]) / stats[s][1]}) for s, f in d.items()}
          for split, d in view.items()}


def affine_mapped(view: Mapping[str, Mapping], key: str) -> dict[str, dict]:
  """Each sensor's `key` in every split mapped into the other sensor's space by a ridge
  regression fitted on the train split's pairs (rows paired across sensors); a probe
  trained on sensor A then meets sensor B's frames mapped into A's space. Returned as
  {split: {sensor: feats}} where the test sensor's rows are the mapped ones: the
  'across' figures of a probe on it are A's probe on B mapped to A."""
  first, second = sensors_lib.TOUCH2TOUCH
  maps = {}
  for src, dst in ((second, first), (first, second)):
    x, y = view["train"][src][key].astype(np.float64), view["train"][dst][key].astype(np.float64)
    xm, ym = x.mean(0), y.mean(0)
    xc = x - xm
    reg = RIDGE * np.mean(np.var(x, 0)) * len(x)
    w = np.linalg.solve(xc.T @ xc + reg * np.eye(x.shape[1]), xc.T @ (y - ym))
    maps[src] = lambda v, w=w, xm=xm, ym=ym: ((v - xm) @ w + ym).astype(np.float32)
  out = {}
  for split, d in view.items():
    out[split] = {s: dict(f) for s, f in d.items()}
    if split != "train":  # Test rows of each sensor, in the other's space.
      for s in (first, second):
        out[split][s][key] = maps[s](d[s][key])
  return out


def per_tool_accuracy(view: Mapping[str, Mapping], settings) -> dict[str, dict[str, float]]:
  """Unseen tools: {direction: {tool id: accuracy %}} of probes trained on the validation
  view's training half (unseen_tools_val) and tested on its other half."""
  train, test = view["unseen_tools_val"], view["unseen_tools_test"]
  out = {}
  for src in sensors_lib.TOUCH2TOUCH:
    labels, _, classes = probes.remap_labels(train[src]["tool"])
    params, predict = probes.fit_linear_probe(train[src][settings.feature], labels, len(classes),
                                              **base.head_kwargs(settings, settings.seed))
    for dst in sensors_lib.TOUCH2TOUCH:
      _, test_idx, _ = probes.remap_labels(train[src]["tool"], test[dst]["tool"])
      correct = probes.correct_rows(predict, params, test[dst][settings.feature], test_idx)
      tools = np.asarray(test[dst]["tool"])
      out[sensors_lib.direction(src, dst)] = {
          str(int(t)): float(100 * correct[tools == t].mean()) for t in np.unique(tools)}
  return out


def train_share_curve(view: Mapping[str, Mapping], settings) -> dict[str, dict[str, float]]:
  """Unseen tools within / across with the probe trained on a share of its training
  half's grasps (the first grasps of features.grasp_half's order)."""
  out = {}
  train = view["unseen_tools_val"]
  first = next(iter(train.values()))
  grasps = np.unique(np.stack([first["tool"], first["grasp_id"]], 1), axis=0)
  order = np.random.default_rng(0).permutation(len(grasps))
  for share in TRAIN_SHARES:
    keep = {tuple(g) for g in grasps[order[:max(1, int(round(share * len(grasps))))]]}
    rows = np.asarray([(int(t), int(g)) in keep for t, g in zip(first["tool"], first["grasp_id"])])
    part = dict(view, unseen_tools_val={s: {k: np.asarray(v)[rows] for k, v in f.items()}
                                        for s, f in train.items()})
    figures = probe_figures(part, settings)
    out[f"{share:g}"] = {k: figures[f"unseen_tools/{k}"] for k in ("within", "across")}
  return out


def tools_partners(view: Mapping[str, Mapping], config) -> dict[str, float]:
  """partners' shares (percent) on unseen tools' validation frames (both halves)."""
  found = {"unseen_tools": features_lib.concat_features([view["unseen_tools_val"],
                                                         view["unseen_tools_test"]])}
  settings = ml_collections.ConfigDict(dict(config.evals.partners.to_dict(), split="unseen_tools"))
  return partners.summarise(partners.evaluate(found, settings, base.Context()))


# The logged validation curves the report follows over training (evaluators' keys, no prefix).
CURVE_KEYS = tuple(f"{setting}/{key}" for setting in ("unseen_grasps", "unseen_tools")
                   for key in ("knn_across", "retrieval_R@1", "alignment_z"))


def learning_curves(run_dir: str, keys: Sequence[str] = CURVE_KEYS) -> dict[str, list]:
  """{key: [[step, value], ...]} from the run's metrics.jsonl (keys it never logged left out)."""
  metrics = metrics_writer.read_metrics(run_dir)
  found = {k: [[m["step"], float(m[f"eval/{k}"])] for m in metrics if f"eval/{k}" in m]
           for k in keys}
  return {k: v for k, v in found.items() if v}


def diagnose(run_dir: str, ds: dataset_lib.PairedDataset, cuts: Sequence[float] = CUTS
             ) -> dict[str, Any]:
  """Every diagnostic of the module docstring for one run."""
  encoder = inference.load_run(run_dir)
  config = encoder.config
  settings = config.evals.linear_probe
  batch = config.eval_batch_size
  net = encoder.batch_norm()
  out: dict[str, Any] = {"run": run_dir, "step": encoder.step, "tool_names": list(ds.tool_names),
                         "bn_stats": bn_stats_lib.bn_stats_mode(encoder)}
  own_view = validation_view(embed_splits(encoder, ds, batch))
  out["own"] = probe_figures(own_view, settings)
  out["tools_per_tool"] = {"own": per_tool_accuracy(own_view, settings)}
  out["tools_partners"] = {"own": tools_partners(own_view, config)}
  out["tools_train_share"] = {"own": train_share_curve(own_view, settings)}
  out["curves"] = learning_curves(run_dir)
  out["batch_size"] = int(config.train.global_batch_size)
  if net is None or net.mode != "per_sensor":  # One set already (or none): nothing to mix.
    return out
  shape = (encoder.image_size, encoder.image_size, 3)
  out["layers"] = layer_gaps(net, shape)
  paths = bn_stats_lib.layer_paths(net, sensors_lib.TOUCH2TOUCH[0], shape)
  out["partial"] = []
  for cut in cuts:
    k = int(round(cut * len(paths)))
    for order, own in (("per-sensor first", set(paths[:k])), ("per-sensor last", set(paths[len(paths) - k:]))):
      if order == "per-sensor last" and cut in (0.0, 1.0):
        continue  # The same as 'first' at both ends.
      variant = encoder.with_batch_stats(mixed_stats(net, shape, own), f"mixed_{order}_{k}")
      figures = probe_figures(validation_view(embed_splits(variant, ds, batch)), settings)
      out["partial"].append({"cut": cut, "layers": k, "of": len(paths), "order": order,
                             **{f"{s}/{kind}": figures[f"{s}/{kind}"]
                                for s in ("unseen_grasps", "unseen_tools")
                                for kind in ("within", "across")}})
  shared = bn_stats_lib.with_bn_stats(encoder, "shared", ds, batch_size=batch)
  shared_view = validation_view(embed_splits(shared, ds, batch))
  out["shared"] = probe_figures(shared_view, settings)
  out["shared_standardised"] = probe_figures(standardised(shared_view, settings.feature), settings)
  out["shared_affine"] = probe_figures(affine_mapped(shared_view, settings.feature), settings)
  out["own_standardised"] = probe_figures(standardised(own_view, settings.feature), settings)
  out["tools_per_tool"]["shared"] = per_tool_accuracy(shared_view, settings)
  out["tools_partners"]["shared"] = tools_partners(shared_view, config)
  out["tools_train_share"]["shared"] = train_share_curve(shared_view, settings)
  return out


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(prog="transfer-diagnostics", description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--runs", required=True, help="comma-separated CTTP run directories")
  parser.add_argument("--workdir", required=True)
  parser.add_argument("--data-dir", help="the dataset (default: each run's)")
  parser.add_argument("--cuts", default=",".join(f"{c:g}" for c in CUTS),
                      help="comma-separated shares of the BatchNorm layers that keep per-sensor "
                      "statistics in 'partial' (each costs two embeddings of the train split; "
                      "default: %(default)s)")
  args = parser.parse_args(argv)
  try:
    cuts = tuple(float(c) for c in args.cuts.split(","))
  except ValueError:
    parser.error(f"--cuts: {args.cuts!r} is not a comma-separated list of numbers")
  if not all(0.0 <= c <= 1.0 for c in cuts):
    parser.error(f"--cuts: {args.cuts!r}: each share must be in [0, 1]")
  runs = [os.path.abspath(r) for r in args.runs.split(",")]
  missing = [r for r in runs if not os.path.isdir(os.path.join(r, "checkpoints"))]
  if missing:
    parser.error(f"--runs: {', '.join(missing)} holds no checkpoints (not a trained run)")
  started = time.time()
  workdir = os.path.abspath(args.workdir)
  os.makedirs(workdir, exist_ok=True)
  found, datasets = [], {}
  for run_dir in runs:
    data_dir = args.data_dir or inference.load_run(run_dir).config.data.dir
    ds = datasets.setdefault(data_dir, dataset_lib.open_dataset(data_dir))
    found.append(diagnose(run_dir, ds, cuts))
    print(f"[transfer] {run_dir}: own across {found[-1]['own']['unseen_grasps/across']:.1f}"
          + (f", shared {found[-1]['shared']['unseen_grasps/across']:.1f}" if "shared" in found[-1]
             else ""), flush=True)
  head = common.report_provenance(runs, started, list(datasets.values()))
  if report_lib.has_curve_plot(found):
    labels = [os.path.basename(r) for r in runs]
    labels = labels if len(set(labels)) == len(labels) else runs  # Two runs' names may match.
    reports.plot_learning_curves({label: [r] for label, r in zip(labels, runs)},
                                 os.path.join(workdir, "transfer_curves.png"), CURVE_KEYS,
                                 batch_size=found[0]["batch_size"], title="Learning curves per run")
  io_util.write_json_atomic(os.path.join(workdir, "transfer_results.json"),
                            {"provenance": head, "runs": found})
  io_util.write_text_atomic(os.path.join(workdir, "transfer_report.md"),
                            report_lib.markdown_report(found, head))
  print(f"[transfer] wrote {workdir}/transfer_report.md")


def run() -> None:
  common.console_entry("transfer-diagnostics", main)


if __name__ == "__main__":
  run()
