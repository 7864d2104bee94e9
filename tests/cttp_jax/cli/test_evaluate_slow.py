"""cttp-eval end to end on a tiny run (the slow tier): outputs, the config.evals subset,
cache safety, bad input, the notebook."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

from cttp_jax import inference
from cttp_jax.cli import evaluate as cttp_eval
from cttp_jax.configs import tiny
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.evaluation import features as features_lib
from cttp_jax.evaluation import registry
from cttp_jax.rundir import provenance
from cttp_jax.training import cttp
from tests import paths

pytestmark = pytest.mark.slow
REPO = paths.REPO


@pytest.fixture(scope="module")
def tiny_run(tiny_dataset_dir, tmp_path_factory):
  workdir = str(tmp_path_factory.mktemp("run"))
  config = tiny.get_config()
  config.data.dir = tiny_dataset_dir
  cttp.train(config, workdir)
  cttp_eval.main(["--workdir", workdir])
  return workdir


def test_cttp_eval_writes_results_tables_and_plots(tiny_run):
  out = os.path.join(tiny_run, "eval")
  for name in ("results.json", "classification.md", "classification.tex", "pose_unseen_grasps.md",
               "pose_unseen_tools.tex", "tsne_cttp.png"):
    assert os.path.exists(os.path.join(out, name)), name
  with open(os.path.join(out, "results.json")) as f:
    results = json.load(f)["CTTP"]
  c = results["classification"]
  assert set(c) == {"unseen_grasps", "unseen_tools"}
  assert c["unseen_grasps"]["num_classes"] == 9 and c["unseen_tools"]["num_classes"] == 3
  for setting in c:
    assert {"B->B", "G->G", "B->G", "G->B", "within", "across"} <= set(c[setting])
    assert {"within", "across"} <= set(results["pose"][setting])
  assert results["insertion_proxy"]["num_trials"] == 30
  assert "offline proxy" in results["insertion_proxy"]["note"]
  table = open(os.path.join(out, "classification.md")).read()
  assert "| CTTP | per_sensor |" in table and "| CTTP | shared |" in table
  # Every evaluator of the tiny config's evals wrote its part, and nothing else is there.
  assert set(results) == {"feature", "classification", "pose", "alignment", "insertion_proxy",
                          "knn", "retrieval", "partners", "tsne_png", "encoder", "inputs", "method",
                          "bn_stats", "code", "paper_classification"}
  assert results["code"] == provenance.code_identity()  # The code that computed them.
  assert results["bn_stats"] == "per_sensor"
  with open(os.path.join(out, "results.json")) as f:  # The shared BN statistics too.
    shared = json.load(f)["CTTP (shared BN)"]
  assert shared["encoder"]["bn_stats"] == "shared" and "classification" in shared
  assert results["retrieval"]["split"] == "unseen_grasps_test"
  assert results["retrieval"]["z"]["gallery_size"] == 32  # tiny's gallery.
  assert set(results["knn"]["unseen_tools"]) >= {"B->B", "G->G", "B->G", "G->B", "within", "across"}


def test_cttp_eval_runs_only_the_named_evaluators(tiny_run, tmp_path, capsys):
  out = str(tmp_path / "eval")
  cttp_eval.main(["--workdir", tiny_run, "--out", out, "--evals", "retrieval,alignment"])
  with open(os.path.join(out, "results.json")) as f:
    results = json.load(f)["CTTP"]
  assert set(results) == {"retrieval", "alignment", "encoder", "inputs", "method", "bn_stats",
                          "code"}
  # No probe ran, so no table; only the test splits were embedded.
  assert sorted(os.listdir(out)) == ["bn_shared", "features", "results.json"]
  assert sorted(os.listdir(os.path.join(out, "features"))) == [
      "unseen_grasps_test.json", "unseen_grasps_test.npz", "unseen_tools_test.json",
      "unseen_tools_test.npz"]
  capsys.readouterr()
  with pytest.raises(SystemExit):
    cttp_eval.main(["--workdir", tiny_run, "--out", out, "--evals", "alignment,bogus"])
  assert capsys.readouterr().err == ("cttp-eval: error: config.evals: unknown evaluator 'bogus'; known: alignment, "
                                     "insertion, knn, linear_probe, paper_probe, partners, pose, retrieval, "
                                     "sensor_pairs, tsne\n")


def test_run_evals_on_a_fixed_subset_from_the_train_state(tiny_run, tiny_dataset_dir):
  """What a training loop's eval hook does: an encoder of the current state, the first rows."""
  saved = inference.load_run(tiny_run)
  state = cttp.train(saved.config, tiny_run)["state"]  # Finished: restored, not trained.
  encoder = inference.from_state(saved.model, state, saved.config)
  assert encoder.step == saved.step
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  evals = registry.select(saved.config.evals, ["retrieval"])
  results = registry.run_evals(encoder, ds, evals, batch_size=16, max_examples=40)
  assert results["retrieval"]["z"]["gallery_size"] == 32
  # The subset is the split's first 40 rows, embedded as the whole split embeds them.
  full = features_lib.compute_features(saved, ds, "unseen_grasps_test", batch_size=16)
  part = features_lib.compute_features(encoder, ds, "unseen_grasps_test", batch_size=16,
                                       max_examples=40)
  assert len(part["bubble"]["h"]) == 40 < len(full["bubble"]["h"])
  np.testing.assert_allclose(part["gelslim"]["z"], full["gelslim"]["z"][:40], rtol=1e-6)
  np.testing.assert_array_equal(part["bubble"]["tool"], full["bubble"]["tool"][:40])


def test_feature_cache_is_reused_only_by_the_same_encoder(tiny_run, tiny_dataset_dir, tmp_path):
  encoder = inference.load_run(tiny_run)
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  cache = os.path.join(tiny_run, "eval", "features")
  feats = features_lib.split_features(encoder, ds, "unseen_tools_test", cache)
  fresh = features_lib.compute_features(encoder, ds, "unseen_tools_test")
  np.testing.assert_allclose(feats["gelslim"]["h"], fresh["gelslim"]["h"], rtol=1e-6)
  # The same features again, labelled as an older checkpoint: refused.
  older = inference.load_run(tiny_run, step=15)
  with pytest.raises(features_lib.FeatureCacheMismatch, match="another encoder"):
    features_lib.split_features(older, ds, "unseen_tools_test", cache)
  copy = str(tmp_path / "features")
  shutil.copytree(cache, copy)
  refreshed = features_lib.split_features(older, ds, "unseen_tools_test", copy, refresh=True)
  assert not np.allclose(refreshed["bubble"]["h"], feats["bubble"]["h"])


def _eval_error(argv, capsys) -> str:
  """cttp-eval's error: one line on stderr, exit status 2."""
  with pytest.raises(SystemExit) as exit_info:
    cttp_eval.main(argv)
  assert exit_info.value.code == 2
  lines = capsys.readouterr().err.splitlines()
  assert len(lines) == 1 and lines[0].startswith("cttp-eval: error: "), lines
  return lines[0]


def test_bad_input_gives_clear_errors(tiny_run, tiny_dataset_dir, tmp_path, capsys):
  assert "not a training run" in _eval_error(["--workdir", str(tmp_path)], capsys)
  no_ckpt = tmp_path / "no_ckpt"
  no_ckpt.mkdir()
  shutil.copy(os.path.join(tiny_run, "config.json"), no_ckpt / "config.json")
  assert "no checkpoints" in _eval_error(["--workdir", str(no_ckpt)], capsys)
  missing = str(tmp_path / "no_data")
  assert f"Dataset directory {missing} does not exist" in _eval_error(
      ["--workdir", tiny_run, "--data-dir", missing], capsys)
  assert "unrecognized arguments: --bogus" in _eval_error(
      ["--workdir", tiny_run, "--bogus"], capsys)
  encoder = inference.load_run(tiny_run)
  ds = dataset_lib.open_dataset(tiny_dataset_dir)
  with pytest.raises(dataset_lib.DatasetError, match="has no split 'unseen_tools_eval'"):
    features_lib.all_features(encoder, ds, ["train", "unseen_tools_eval"], str(tmp_path / "f"))


def test_notebook_runs_on_the_tiny_run(tiny_run, monkeypatch):
  import nbclient  # pylint: disable=g-import-not-at-top
  import nbformat  # pylint: disable=g-import-not-at-top
  monkeypatch.setenv("CTTP_RUN", tiny_run)
  nb = nbformat.read(os.path.join(REPO, "notebooks", "embedding_analysis.ipynb"), as_version=4)
  nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                          resources={"metadata": {"path": REPO}}).execute()
  outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs]
  assert not [o for o in outputs if o.output_type == "error"]
  assert any("image/png" in o.get("data", {}) for o in outputs)
  text = "".join(o.get("text", "") for o in outputs)
  assert "R@1" in text and "within" in text
