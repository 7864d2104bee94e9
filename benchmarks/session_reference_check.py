r"""Does a raw-pixel GelSlim probe read the tool from its session's reference?

  python benchmarks/session_reference_check.py DATA_DIR     # e.g. the `large` build

Each tool is recorded in its own session with one unpressed reference per
finger (as on the real rig), so a difference image carries that reference's
fixed noise: a linear probe on pixels could name the tool from it instead of
from the contact. This trains the probe of docs/reports/scaling/report.md's raw-pixel row
(32 px, lr 3e-3, 100 epochs) on differences with each frame's own reference,
then with another tool's reference of the same finger; if the session were
what the probe reads, the second would collapse. Prints both G->G accuracies
on unseen grasps.
"""
import sys

import numpy as np

from cttp_jax.data import dataset, preprocess, stats
from cttp_jax.evaluation import probes
from data_prep import sensors as sensors_lib

IMAGE_SIZE = 32


def session_references(source) -> dict[tuple[int, int], np.ndarray]:
  """(finger, tool) -> that session's GelSlim reference frame."""
  refs = {}
  for i in range(len(source)):
    e = source[i]
    refs.setdefault((int(e["finger"]), int(e["tool"])), e["gelslim_ref"])
  return refs


def pixels(ds, split: str, norm, swap_reference: bool) -> tuple[np.ndarray, np.ndarray]:
  """Flattened preprocessed GelSlim differences and tool labels; with swap_reference,
  each frame is differenced with the next tool's reference of its finger."""
  source = ds.source(split)
  refs = session_references(source)
  x, y = [], []
  for i in range(len(source)):
    e = source[i]
    finger, tool = int(e["finger"]), int(e["tool"])
    reference = e["gelslim_ref"]
    if swap_reference:
      tools = sorted(t for f, t in refs if f == finger)
      reference = refs[(finger, tools[(tools.index(tool) + 1) % len(tools)])]
    x.append(preprocess.preprocess_sensor(sensors_lib.get("gelslim"), e["gelslim"], reference,
                                          IMAGE_SIZE, norm).reshape(-1))
    y.append(tool)
  return np.stack(x), np.array(y)


def main(data_dir: str) -> None:
  ds = dataset.open_dataset(data_dir)
  norm = preprocess.Normalisation.from_stats(stats.load_or_compute_stats(ds))
  for swap in (False, True):
    x_train, y_train = pixels(ds, "train", norm, swap)
    x_test, y_test = pixels(ds, "unseen_grasps_test", norm, swap)
    train_idx, test_idx, classes = probes.remap_labels(y_train, y_test)
    params, predict = probes.fit_linear_probe(x_train, train_idx, len(classes),
                                              learning_rate=3e-3, epochs=100)
    accuracy = float((np.asarray(predict(params, x_test)).argmax(-1) == test_idx).mean())
    which = "another tool's reference" if swap else "own session reference"
    print(f"G->G raw-pixel probe, {which}: {100 * accuracy:.1f}%", flush=True)


if __name__ == "__main__":
  main(sys.argv[1])
