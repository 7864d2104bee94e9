r"""How much of the tool's identity each sensor's frames carry, and whether it transfers.

  python -m experiments.sensor_diagnostics.run --data-dir /tmp/demo_data [--sizes 32,64]

For a built paired-touch dataset (e.g. `cttp-data build synthetic --config
demo`), per sensor and image size, on unseen grasps (val + test) of the seen
tools, after the training pipeline's preprocessing (cttp_jax.data.preprocess):

  linear   logistic regression on the raw normalised pixels (scikit-learn);
  cnn      a small supervised CNN (4 conv blocks with BatchNorm, global average
           pool, linear head) trained on that sensor's train split;
  cross    the same CNN tested on the other sensor's frames of the same grasps.

These are diagnostics of the data, not targets: the simulator is tuned to the
real frames (data_prep/validation/sim_vs_real.py), never to these numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

# One XLA thread: on a shared 2-core machine this is faster and fairer to others.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                      "intra_op_parallelism_threads=1")

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from sklearn import exceptions
from sklearn import linear_model
from sklearn import preprocessing

from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import preprocess as preprocess_lib
from cttp_jax.data import stats as stats_lib
from data_prep.sensors import TOUCH2TOUCH as SENSORS

EVAL_SPLITS = ("unseen_grasps_val", "unseen_grasps_test")


def load_arrays(ds, splits, size: int, norm, limit: int | None = None):
  """{sensor: (N, size, size, 3) float32} and tool labels, as the pipeline feeds them."""
  prep = preprocess_lib.Preprocess(image_size=size, norm=norm)
  images = {s: [] for s in SENSORS}
  labels = []
  for split in splits:
    source = ds.source(split)
    count = len(source) if limit is None else min(limit, len(source))
    for i in np.linspace(0, len(source) - 1, count).astype(int):
      ex = prep.map(source[int(i)])
      for s in SENSORS:
        images[s].append(ex[s])
      labels.append(int(ex["tool"]))
  return {s: np.stack(v) for s, v in images.items()}, np.array(labels)


class SmallCNN(nn.Module):
  """Four 3x3 conv blocks (16, 32, 64, 64 channels; BatchNorm, ReLU, 2x2 max-pool),
  global average pool, linear head: ~60k parameters."""
  num_classes: int
  widths: tuple[int, ...] = (16, 32, 64, 64)

  @nn.compact
  def __call__(self, x, train: bool):
    for width in self.widths:
      x = nn.Conv(width, (3, 3), use_bias=False)(x)
      x = nn.BatchNorm(use_running_average=not train, momentum=0.9)(x)
      x = nn.max_pool(nn.relu(x), (2, 2), (2, 2))
    return nn.Dense(self.num_classes)(x.mean(axis=(1, 2)))


def train_cnn(x, y, num_classes: int, *, epochs: int, seed: int, batch: int = 64, lr: float = 3e-3):
  """AdamW with a cosine decay; returns predict(images) -> labels."""
  model = SmallCNN(num_classes)
  variables = model.init(jax.random.PRNGKey(seed), x[:1], False)
  params, batch_stats = variables["params"], variables["batch_stats"]
  tx = optax.adamw(optax.cosine_decay_schedule(lr, epochs * (len(x) // batch)), weight_decay=1e-4)
  opt_state = tx.init(params)

  @jax.jit
  def step(params, batch_stats, opt_state, xb, yb):
    def loss_fn(p):
      logits, updates = model.apply({"params": p, "batch_stats": batch_stats}, xb, True,
                                    mutable=["batch_stats"])
      loss = optax.softmax_cross_entropy_with_integer_labels(logits, yb).mean()
      return loss, updates["batch_stats"]
    grads, batch_stats = jax.grad(loss_fn, has_aux=True)(params)
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), batch_stats, opt_state

  rng = np.random.default_rng(seed)
  for _ in range(epochs):
    order = rng.permutation(len(x))
    for start in range(0, len(x) - batch + 1, batch):  # Drop the ragged batch: one jit shape.
      idx = order[start:start + batch]
      params, batch_stats, opt_state = step(params, batch_stats, opt_state, x[idx], y[idx])
  variables = {"params": params, "batch_stats": batch_stats}
  predict = jax.jit(lambda xb: jnp.argmax(model.apply(variables, xb, False), -1))
  return lambda xs: np.concatenate([np.asarray(predict(xs[i:i + 256]))
                                    for i in range(0, len(xs), 256)])


def _flat(images: np.ndarray) -> np.ndarray:
  """Pixels as features; a depth sensor's three channels are one repeated."""
  if np.array_equal(images[..., 0], images[..., 1]):
    images = images[..., :1]
  return images.reshape(len(images), -1)


def linear_probe(x_train, y_train, x_test, y_test) -> float:
  """Multinomial logistic regression (L2, C = 0.1) on standardised pixels.
  It stops at 200 L-BFGS iterations; test accuracy is stable well before."""
  scaler = preprocessing.StandardScaler().fit(_flat(x_train))
  clf = linear_model.LogisticRegression(max_iter=200, C=0.1)
  with warnings.catch_warnings():
    warnings.simplefilter("ignore", exceptions.ConvergenceWarning)
    clf.fit(scaler.transform(_flat(x_train)), y_train)
  return float((clf.predict(scaler.transform(_flat(x_test))) == y_test).mean())


def diagnose(data_dir: str, sizes, epochs: int, seeds, limit: int | None) -> dict:
  ds = dataset_lib.open_dataset(data_dir)
  norm = preprocess_lib.Normalisation.from_stats(stats_lib.load_or_compute_stats(ds))
  results = {"dataset": ds.directory, "fingerprint": ds.fingerprint(), "epochs": epochs,
             "seeds": list(seeds), "by_size": {}}
  for size in sizes:
    x_tr, y_tr = load_arrays(ds, ("train",), size, norm, limit)
    x_te, y_te = load_arrays(ds, EVAL_SPLITS, size, norm, limit)
    classes = np.unique(y_tr)
    remap = {c: i for i, c in enumerate(classes)}
    y_tr = np.array([remap[c] for c in y_tr])
    y_te = np.array([remap.get(c, -1) for c in y_te])
    row = {"num_train": int(len(y_tr)), "num_test": int(len(y_te)),
           "chance": float(np.bincount(y_te[y_te >= 0]).max() / len(y_te))}
    for sensor in SENSORS:
      other = [s for s in SENSORS if s != sensor][0]
      start = time.time()
      row[f"{sensor}.linear"] = linear_probe(x_tr[sensor], y_tr, x_te[sensor], y_te)
      row[f"{sensor}.linear_s"] = round(time.time() - start, 1)
      start = time.time()
      within, cross = [], []
      for seed in seeds:
        predict = train_cnn(x_tr[sensor], y_tr, len(classes), epochs=epochs, seed=seed)
        within.append(float((predict(x_te[sensor]) == y_te).mean()))
        cross.append(float((predict(x_te[other]) == y_te).mean()))
      row[f"{sensor}.cnn"] = float(np.mean(within))
      row[f"{sensor}.cnn_on_{other}"] = float(np.mean(cross))
      row[f"{sensor}.cnn_s"] = round(time.time() - start, 1)
    results["by_size"][str(size)] = row
    print(f"{size} px: " + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                                      for k, v in row.items()), flush=True)
  return results


def markdown(results: dict) -> str:
  lines = ["| size | sensor | linear probe | CNN | CNN on the other sensor |",
           "|---|---|---|---|---|"]
  for size, row in results["by_size"].items():
    for sensor in SENSORS:
      other = [s for s in SENSORS if s != sensor][0]
      lines.append(f"| {size} | {sensor} | {100 * row[f'{sensor}.linear']:.1f} % | "
                   f"{100 * row[f'{sensor}.cnn']:.1f} % | "
                   f"{100 * row[f'{sensor}.cnn_on_{other}']:.1f} % |")
  first = next(iter(results["by_size"].values()))
  lines.append(f"\n{first['num_train']} train, {first['num_test']} test examples; "
               f"majority class {100 * first['chance']:.1f} %; CNN: mean of seeds "
               f"{results['seeds']}, {results['epochs']} epochs.")
  return "\n".join(lines)


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--data-dir", required=True)
  parser.add_argument("--sizes", default="32,64")
  parser.add_argument("--epochs", type=int, default=20)
  parser.add_argument("--seeds", default="0")
  parser.add_argument("--limit", type=int, default=None,
                      help="at most this many examples per split (evenly spaced)")
  parser.add_argument("--json")
  args = parser.parse_args(argv)
  try:
    sizes = [int(s) for s in args.sizes.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
  except ValueError:
    raise SystemExit(f"sensor_diagnostics: --sizes and --seeds take comma-separated integers, "
                     f"got {args.sizes!r} and {args.seeds!r}") from None
  start = time.time()
  try:
    results = diagnose(args.data_dir, sizes, args.epochs, seeds, args.limit)
  except dataset_lib.DatasetError as e:
    raise SystemExit(f"sensor_diagnostics: {e}") from None
  results["seconds"] = round(time.time() - start, 1)
  print(markdown(results))
  print(f"({results['seconds']} s)")
  if args.json:
    with open(args.json, "w", encoding="utf-8") as f:
      json.dump(results, f, indent=1)


if __name__ == "__main__":
  sys.exit(main())
