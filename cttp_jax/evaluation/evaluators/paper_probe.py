"""The authors' linear-probe protocol (MMintLab/CTTP joint_embedding_learning/evaluation.py),
reproduced step by step so that a figure can stand beside the paper's chart; labelled
as the paper's. Our own probe (linear_probe) is the one every other figure uses.

What the authors do, and what this evaluator does the same way:
  * Rows in their order: each split is their ConcatDataset, the right finger's three
    interleaved subsets (each in its random_split order), then the left finger's
    (data_prep/splits.py authors_order, rebuilt from the dataset's metadata); their
    feature loaders drop the last partial batch of `batch_size`.
  * Unseen grasps: the probe of a sensor trains on the first `train_rows` (5,000) rows of
    a shuffled pass over train (a random draw, separately per sensor), and is tested on
    unseen_grasps_test.
  * Unseen tools: unseen_tools_test alone, cut 80 / 10 / 10 in that order: the probe
    trains on the first 80 % and is tested on the last 10 %. The cut ignores grasps:
    the tested rows are left-finger frames whose grasps' right-finger frames are among
    the training rows, so the probe has seen each tested grasp through the other
    finger. `leaked_test_share` measures it; `unseen_tools_grasp_clean` repeats the
    protocol with the cut made between grasps instead (their order, 80 / 10 / 10 of
    the grasps), so the leak's effect is measured on the same features.
  * Training: one linear layer with torch's init (weight and bias uniform in
    +-1/sqrt(D)), Adam at `learning_rate`, cross-entropy, batches of `batch_size` in
    order (no shuffle), the last partial batch dropped, `epochs` epochs.
  * Accuracy: the mean of per-batch accuracies over whole batches (a partial last
    batch dropped); "within" is the mean of B->B and G->G, "across" of B->G and G->B
    (base.pooled_sensors; every other direction of the features' sensors is reported too).
Beside each figure: a 95 % bootstrap interval over the grasps of the rows scored.

Settings: feature, seed (the train draw and the init), learning_rate, epochs,
batch_size, train_rows. Reads train, unseen_grasps_test and unseen_tools_test (the test
splits as the authors made them: it refuses other rows).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import flax.linen as nn
import jax.numpy as jnp
import numpy as np
import optax

from cttp_jax.evaluation import bootstrap
from cttp_jax.evaluation import probes
from cttp_jax.evaluation.evaluators import base
from data_prep import sensors as sensors_lib
from data_prep import splits as splits_lib

RESULT_KEY = "paper_classification"
FIELDS = ("feature", "seed", "learning_rate", "epochs", "batch_size", "train_rows")
SPLITS = ("train", "unseen_grasps_test", "unseen_tools_test")
TRAIN_SHARE, VAL_SHARE = 0.8, 0.1  # The authors' cut of unseen_tools_test.
FINGERS = (0, 1)  # Their ConcatDataset: the right finger (0) first, then the left.


def splits(config) -> tuple[str, ...]:
  del config
  return SPLITS


def torch_linear_init(num_features: int, num_classes: int, rng: np.random.Generator) -> dict:
  """torch.nn.Linear's default init (kaiming_uniform(a=sqrt(5)) for the weight, and the
  bias): both uniform in +-1/sqrt(fan_in). As flax Dense params (kernel [D, C])."""
  bound = 1.0 / math.sqrt(num_features)
  return {"kernel": jnp.asarray(rng.uniform(-bound, bound, (num_features, num_classes)),
                                jnp.float32),
          "bias": jnp.asarray(rng.uniform(-bound, bound, num_classes), jnp.float32)}


def fit_in_order(x: np.ndarray, labels: np.ndarray, num_classes: int, *, learning_rate: float,
                 epochs: int, batch_size: int, params: dict) -> dict:
  """The authors' probe training: batches in row order, the last partial one dropped,
  Adam on the mean cross-entropy, from `params`. Returns the trained params."""
  num_batches = len(x) // batch_size
  if num_batches == 0:
    raise ValueError(f"the paper protocol's probe needs at least one batch of {batch_size} "
                     f"training rows, got {len(x)}")
  module = nn.Dense(num_classes)
  idx = jnp.arange(num_batches * batch_size, dtype=jnp.int32).reshape(num_batches, batch_size)
  weight = jnp.ones(idx.shape, jnp.float32)
  x, y = jnp.asarray(x, jnp.float32), jnp.asarray(labels, jnp.int32)
  opt_state = optax.adam(learning_rate).init(params)
  lr = jnp.float32(learning_rate)
  for _ in range(epochs):
    params, opt_state, _ = probes._epoch(module, "xent", params, opt_state, lr, x, y, idx, weight)  # pylint: disable=protected-access
  return params


def batch_mean_accuracy(params: dict, x: np.ndarray, labels: np.ndarray, batch_size: int
                        ) -> tuple[float | None, np.ndarray]:
  """(mean of per-batch accuracies over whole batches, per-row correctness of the rows
  scored); None when there is no whole batch (the authors' code divides by zero)."""
  usable = len(x) // batch_size * batch_size
  if usable == 0:
    return None, np.zeros(0, bool)
  logits = np.asarray(nn.Dense(len(params["bias"])).apply({"params": params},
                                                          jnp.asarray(x[:usable], jnp.float32)))
  correct = logits.argmax(1) == np.asarray(labels[:usable])
  return float(correct.reshape(-1, batch_size).mean(1).mean()), correct


def _metadata_grasps(metadata: Mapping[str, Any]) -> dict[str, list[int]]:
  """{tool: grasp ids} of every tool, from a built dataset's metadata."""
  if "num_grasps_per_tool" in metadata:  # synthetic_touch: every tool the same grasps.
    tools = list(metadata["seen_tools"]) + list(metadata["unseen_tools"])
    return {t: list(range(int(metadata["num_grasps_per_tool"]))) for t in tools}
  if "grasps_per_tool" in metadata:  # touch2touch: per group and tool.
    return {t: list(range(int(n))) for t, n in metadata["grasps_per_tool"]["train"].items()}
  raise ValueError("the paper protocol rebuilds the authors' row order from the dataset's "
                   "metadata, which has neither 'num_grasps_per_tool' (synthetic_touch) nor "
                   "'grasps_per_tool' (touch2touch); rebuild the dataset")


def authors_rows(metadata: Mapping[str, Any], tool_names: Sequence[str]
                 ) -> dict[str, list[tuple[int, int, int]]]:
  """split -> its rows (tool id, finger, grasp id) in the authors' ConcatDataset order."""
  for key in ("seen_tools", "unseen_tools", "split_permutation"):
    if key not in metadata:
      raise ValueError(f"the paper protocol needs the dataset metadata's {key!r}, which this "
                       "dataset lacks; rebuild it")
  order = splits_lib.authors_order(_metadata_grasps(metadata), metadata["seen_tools"],
                                   metadata["unseen_tools"], int(metadata.get("split_seed", 0)),
                                   metadata["split_permutation"])
  ids = {name: i for i, name in enumerate(tool_names)}
  return {split: [(ids[t], f, g) for f in FINGERS for t, g in grasps]
          for split, grasps in order.items()}


def in_authors_order(feats: Mapping[str, Mapping], rows: Sequence[tuple[int, int, int]],
                     split: str, batch_size: int) -> dict:
  """{sensor: feats} reordered as the authors' loader reads `split` (rows absent from
  the dataset skipped), less its last partial batch."""
  first = next(iter(feats.values()))
  keys = list(zip(np.asarray(first["tool"]).tolist(), np.asarray(first["finger"]).tolist(),
                  np.asarray(first["grasp_id"]).tolist()))
  position = {row: i for i, row in enumerate(rows)}
  strange = [k for k in keys if k not in position]
  if strange:
    raise ValueError(f"the paper protocol reads {split} as the authors made it; "
                     f"{len(strange)} of these rows (e.g. tool, finger, grasp {strange[0]}) are "
                     "not among its rows (validation data, or another split?)")
  order = np.argsort([position[k] for k in keys], kind="stable")
  order = order[:len(order) // batch_size * batch_size]
  return {s: {k: np.asarray(v)[order] for k, v in d.items()} for s, d in feats.items()}


def _directions(train: Mapping[str, Mapping], test: Mapping[str, Mapping], config,
                num_classes_of: Sequence[int]) -> dict[str, Any]:
  """One probe per training sensor, scored on every test sensor: every direction, then
  within and across over base.pooled_sensors' directions, each with its bootstrap
  interval over the scored rows' grasps."""
  classes = np.asarray(num_classes_of)
  out, correct = {}, {}
  for i, (src, train_feats) in enumerate(train.items()):
    x = np.asarray(train_feats[config.feature])
    params = torch_linear_init(x.shape[1], len(classes),
                               np.random.default_rng([config.seed, 1, i]))
    params = fit_in_order(x, np.searchsorted(classes, train_feats["tool"]), len(classes),
                          learning_rate=config.learning_rate, epochs=config.epochs,
                          batch_size=config.batch_size, params=params)
    for dst, test_feats in test.items():
      accuracy, correct[src, dst] = batch_mean_accuracy(
          params, np.asarray(test_feats[config.feature]),
          np.searchsorted(classes, test_feats["tool"]), config.batch_size)
      out[sensors_lib.direction(src, dst)] = {"accuracy": accuracy,
                                              "num_test": int(len(correct[src, dst]))}
  for name, pairs in sensors_lib.directions(base.pooled_sensors(list(train))).items():
    values = [out[sensors_lib.direction(*p)]["accuracy"] for p in pairs]
    if not pairs or None in values:
      out[name] = None
      continue
    out[name] = float(np.mean(values))
    n = len(correct[pairs[0]])
    parts = [(correct[p], *base.grasps_of({k: v[:n] for k, v in test[p[1]].items()}, "paper probe"))
             for p in pairs]
    out[f"{name}_ci95"] = bootstrap.mean_accuracy_interval(parts, seed=config.seed)
  return out


def _cut(feats: Mapping[str, Mapping], start: int, stop: int) -> dict:
  return {s: {k: np.asarray(v)[start:stop] for k, v in d.items()} for s, d in feats.items()}


def _grasp_cut(feats: Mapping[str, Mapping]) -> tuple[dict, dict]:
  """(train, test) of unseen_tools_test cut 80 / 10 / 10 between grasps, in the order
  their first rows come: the authors' protocol without the leak."""
  first = next(iter(feats.values()))
  grasp = np.asarray(first["tool"], np.int64) * 10**6 + np.asarray(first["grasp_id"], np.int64)
  _, first_row = np.unique(grasp, return_index=True)
  ordered = grasp[np.sort(first_row)]
  n = len(ordered)
  train_g = set(ordered[:int(TRAIN_SHARE * n)].tolist())
  test_g = set(ordered[int(TRAIN_SHARE * n) + int(VAL_SHARE * n):].tolist())
  pick = lambda keep: {s: {k: np.asarray(v)[np.isin(grasp, list(keep))] for k, v in d.items()}
                       for s, d in feats.items()}
  return pick(train_g), pick(test_g)


def evaluate(features: Mapping, config, context: base.Context) -> dict[str, Any]:
  if context.dataset_metadata is None or context.tool_names is None:
    raise ValueError("the paper protocol needs the dataset's metadata and tool names")
  rows = authors_rows(context.dataset_metadata, context.tool_names)
  sensors = base.sensors_of(features, SPLITS)
  bs = config.batch_size
  train = {s: features["train"][s] for s in sensors}
  draws = {}
  for i, s in enumerate(sensors):  # A shuffled pass per sensor, its first train_rows rows.
    n = len(train[s]["tool"]) // bs * bs
    pick = np.random.default_rng([config.seed, 0, i]).permutation(len(train[s]["tool"]))[:n]
    draws[s] = {k: np.asarray(v)[pick[:config.train_rows]] for k, v in train[s].items()}
  grasps_test = in_authors_order({s: features["unseen_grasps_test"][s] for s in sensors},
                                 rows["unseen_grasps_test"], "unseen_grasps_test", bs)
  seen = np.unique([t for t, _, _ in rows["train"]])  # The authors' n_classes_training.
  out = {"unseen_grasps": {**_directions(draws, grasps_test, config, seen),
                           "train_rows": {s: int(len(draws[s]["tool"])) for s in sensors}}}
  tools = in_authors_order({s: features["unseen_tools_test"][s] for s in sensors},
                           rows["unseen_tools_test"], "unseen_tools_test", bs)
  n = len(tools[sensors[0]]["tool"])
  train_part = _cut(tools, 0, int(TRAIN_SHARE * n))
  test_part = _cut(tools, int(TRAIN_SHARE * n) + int(VAL_SHARE * n), n)
  unseen = np.unique([t for t, _, _ in rows["unseen_tools_test"]])  # n_classes_test.
  grasp_of = lambda f: set(zip(np.asarray(f["tool"]).tolist(), np.asarray(f["grasp_id"]).tolist()))
  trained_grasps = grasp_of(train_part[sensors[0]])
  test_grasps = list(zip(np.asarray(test_part[sensors[0]]["tool"]).tolist(),
                         np.asarray(test_part[sensors[0]]["grasp_id"]).tolist()))
  leaked = float(np.mean([g in trained_grasps for g in test_grasps])) if test_grasps else None
  clean_train, clean_test = _grasp_cut(tools)
  out["unseen_tools"] = {**_directions(train_part, test_part, config, unseen),
                         "num_train": int(len(train_part[sensors[0]]["tool"])),
                         "leaked_test_share": leaked}
  out["unseen_tools_grasp_clean"] = {**_directions(clean_train, clean_test, config, unseen),
                                     "num_train": int(len(clean_train[sensors[0]]["tool"]))}
  return {RESULT_KEY: out}


def summarise(results: Mapping[str, Any]) -> dict[str, float]:
  """paper/<setting>/<within|across> in percent (with their intervals); a figure the
  protocol could not compute (no whole test batch) is left out."""
  out = {}
  for setting, c in results[RESULT_KEY].items():
    for kind in ("within", "across"):
      if c.get(kind) is None:
        continue
      out[f"paper/{setting}/{kind}"] = 100 * c[kind]
      if f"{kind}_ci95" in c:
        out[f"paper/{setting}/{kind}_ci_low"], out[f"paper/{setting}/{kind}_ci_high"] = (
            100 * c[f"{kind}_ci95"][0], 100 * c[f"{kind}_ci95"][1])
    if c.get("leaked_test_share") is not None:
      out[f"paper/{setting}/leaked_test_share"] = 100 * c["leaked_test_share"]
  return out
