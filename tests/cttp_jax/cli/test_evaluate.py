"""cttp-eval's summary line (end to end on a tiny run, its outputs, the config.evals subset,
cache safety, bad input and the notebook: test_evaluate_slow.py)."""

from __future__ import annotations





def test_summary_line_gives_the_figures_of_any_evaluators():
  """`cttp-eval --evals retrieval` (and knn, ...) prints figures, not only result names."""
  from cttp_jax.evaluation import evaluate  # pylint: disable=g-import-not-at-top
  retrieval = {"split": "unseen_grasps_test", "z": {
      "B->G": {"R@1": 0.25}, "G->B": {"R@1": 0.125}, "gallery_size": 32, "chance_R@1": 1 / 32}}
  knn = {s: {"within": 0.5, "across": 0.25} for s in ("unseen_grasps", "unseen_tools")}
  line = evaluate.summary_line({"retrieval": retrieval, "knn": knn, "pose": {}, "method": "CTTP"})
  assert line == ("retrieval z B->G R@1 25.0%, G->B R@1 12.5% (gallery 32, chance 3.1%); k-NN "
                  "tool accuracy unseen grasps within 50.0% / across 25.0%, unseen tools within "
                  "50.0% / across 25.0%; also pose (results.json)")
  assert evaluate.summary_line({"pose": {}, "encoder": {}}) == "computed pose (results.json)"
