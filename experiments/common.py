"""Steps shared by the experiments: get a dataset, train a run, evaluate it.

Each step is resumable: a built dataset is reused, a finished run is not
retrained (an interrupted one resumes from its checkpoint), and an evaluated
run's results are read back instead of recomputed.
"""

from __future__ import annotations

import argparse
import os
from typing import Any

import ml_collections

from cttp_jax import inference
from cttp_jax import train
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import stats as stats_lib
from cttp_jax.evaluation import evaluate
from cttp_jax.evaluation import features as features_lib
from experiments import presets

TSNE_SPLITS = ("unseen_grasps_test", "unseen_tools_test")  # Seen and unseen tools.


def make_parser(prog: str, doc: str) -> argparse.ArgumentParser:
  """The arguments every experiment takes."""
  parser = argparse.ArgumentParser(prog=prog, description=doc,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--preset", default="demo", help=", ".join(presets.PRESETS))
  parser.add_argument("--workdir", required=True)
  parser.add_argument("--data-dir", help="a built dataset (default: build the preset's)")
  return parser


def get_preset(name: str, prog: str) -> presets.Preset:
  try:
    return presets.get_preset(name)
  except ValueError as e:
    raise SystemExit(f"{prog}: error: {e}") from None


def tsne_panel(title: str, eval_dir: str) -> tuple[str, dict, dict]:
  """(title, Bubble features, GelSlim features) of the test splits cached in eval_dir."""
  feats = [features_lib.load_cached(os.path.join(eval_dir, "features"), s)[0] for s in TSNE_SPLITS]
  both = features_lib.concat_features(feats)
  return title, both["bubble"], both["gelslim"]


def ensure_dataset(data_dir: str | None, workdir: str, dataset_config: str,
                   num_workers: int | None = None) -> dataset_lib.PairedDataset:
  """The dataset at data_dir; without one, the simulated dataset in workdir/data
  (built on first use, through the same builder as `cttp-data build`)."""
  if data_dir:
    return dataset_lib.open_dataset(data_dir)
  data_dir = os.path.join(workdir, "data")
  try:
    return dataset_lib.open_dataset(data_dir)
  except dataset_lib.DatasetError:
    pass
  from data_prep.builders.synthetic_touch import synthetic_touch_dataset_builder as b  # pylint: disable=g-import-not-at-top
  builder = b.Builder(config=dataset_config, data_dir=data_dir, num_workers=num_workers)
  builder.download_and_prepare()
  ds = dataset_lib.open_dataset(str(builder.data_path))
  stats_lib.load_or_compute_stats(ds)
  return ds


def train_run(config: ml_collections.ConfigDict, run_dir: str) -> None:
  """Trains (or resumes, or skips a finished) run; the checkpoints tell which."""
  train.train(config, run_dir)


def evaluate_run(run_dir: str, ds: dataset_lib.PairedDataset, name: str = "CTTP",
                 plots: bool = False) -> dict[str, Any]:
  """results.json of a trained run, computed once (features are cached too)."""
  out = os.path.join(run_dir, "eval")
  encoder = inference.load_run(run_dir)
  path = os.path.join(out, "results.json")
  if os.path.exists(path):
    cached = evaluate.load_results(out).get(name)
    if cached and cached.get("encoder", {}).get("step") == encoder.step:
      return cached
  results = evaluate.evaluate_encoder(encoder, ds, out, encoder.config.eval, name=name,
                                      plots=plots)
  evaluate.write_report({name: results}, out)
  return results
