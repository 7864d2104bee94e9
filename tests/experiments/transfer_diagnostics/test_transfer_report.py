"""The transfer diagnostics' report of a run with one set of statistics (fast)."""

from __future__ import annotations

from experiments.transfer_diagnostics import report


def test_a_one_set_runs_tables_are_apart():
  """A run with one set of statistics has no mixed-statistics tables; its first table still
  ends before the per-tool one starts (markdown would join them)."""
  figures = {k: 50.0 for k in report.KEYS}
  found = {"run": "r", "step": 3, "bn_stats": "shared", "own": figures,
           "tool_names": ["a", "b"],
           "tools_per_tool": {"own": {"B->G": {"0": 10.0, "1": 20.0}}},
           "tools_partners": {"own": {"partners/same_tool": 1.0, "partners/near_pose_other_tool": 2.0,
                                      "partners/near_pose": 3.0, "partners/chance_same_tool": 4.0}},
           "tools_train_share": {"own": {"0.5": {"within": 1.0, "across": 2.0}}}}
  lines = report.run_section(found)
  first = lines.index("| own statistics | 50.0 | 50.0 | 50.0 | 50.0 |")
  assert lines[first + 1] == "" and lines[first + 2].startswith("Unseen tools, per tool")
  assert "| B->G | 10.0 | 20.0 |" in lines and "| own | 1.0 | 2.0 | 3.0 | 4.0 |" in lines


def test_curves_read_back_from_metrics_at_first_middle_and_last_step(tmp_path):
  """learning_curves reads metrics.jsonl's eval keys (lines without them skipped); the report
  shows each curve at its first, middle and last logged step."""
  import json

  from experiments.transfer_diagnostics import run

  lines = [{"step": 50, "loss": 3.0},
           {"step": 100, "eval/unseen_tools/alignment_z": 0.40, "eval/unseen_tools/knn_across": 30.0},
           {"step": 200, "eval/unseen_tools/alignment_z": 0.67},
           {"step": 300, "eval/unseen_tools/alignment_z": 0.86, "eval/unseen_tools/knn_across": 50.0}]
  (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(l) + "\n" for l in lines))
  curves = run.learning_curves(str(tmp_path))
  assert curves == {"unseen_tools/knn_across": [[100, 30.0], [300, 50.0]],
                    "unseen_tools/alignment_z": [[100, 0.40], [200, 0.67], [300, 0.86]]}
  text = report.curves_section(curves)
  assert "| unseen_tools/alignment_z | 0.40 (100) | 0.67 (200) | 0.86 (300) |" in text
  assert "| unseen_tools/knn_across | 30.0 (100) | 50.0 (300) | 50.0 (300) |" in text
  assert report.curves_section({}) == []
