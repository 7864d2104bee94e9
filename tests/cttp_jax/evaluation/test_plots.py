"""cttp-train's learning-curve PNG draws the few curves a reader looks at first."""

from __future__ import annotations

import os

from matplotlib.backends import backend_agg

from cttp_jax.evaluation import plots

# Every figure a run with the identity study's train_evals logs (knn, retrieval,
# alignment on unseen grasps and tools), beside the training metrics.
LOGGED = ("retrieval/h_R@1", "retrieval/z_R@1", "unseen_grasps/alignment_z",
          "unseen_grasps/gallery_size", "unseen_grasps/knn_across", "unseen_grasps/knn_within",
          "unseen_grasps/mixing_h", "unseen_grasps/mixing_z", "unseen_grasps/modality_gap_z",
          "unseen_grasps/retrieval_R@1", "unseen_grasps/tool_purity_h",
          "unseen_grasps/tool_purity_z", "unseen_tools/alignment_z", "unseen_tools/gallery_size",
          "unseen_tools/knn_across", "unseen_tools/knn_within", "unseen_tools/mixing_h",
          "unseen_tools/mixing_z", "unseen_tools/modality_gap_z", "unseen_tools/retrieval_R@1",
          "unseen_tools/tool_purity_h", "unseen_tools/tool_purity_z")


def _metrics(eval_keys=LOGGED, steps=(10, 20, 30)):
  out = []
  for i, step in enumerate(steps):
    out.append({"step": step, "loss": 4.0 - i, "grad_norm": 1.0, "pairs_per_s": 200.0})
    out.append({"step": step, **{f"eval/{k}": (128.0 if k.endswith("gallery_size") else 10.0 * i)
                                 for k in eval_keys}})
  return out


def _saved_axes(monkeypatch, metrics, tmp_path):
  figures = []
  real = plots.io_util.save_figure
  monkeypatch.setattr(plots.io_util, "save_figure",
                      lambda fig, path, **kw: (figures.append(fig), real(fig, path, **kw))[1])
  path = plots.learning_curves(metrics, str(tmp_path / "learning_curves.png"))
  assert path and os.path.getsize(path) > 0
  return [ax for ax in figures[0].axes if ax.get_visible()]


def test_the_five_panels_of_a_run_with_curves_and_nothing_else(monkeypatch, tmp_path):
  axes = _saved_axes(monkeypatch, _metrics(), tmp_path)
  assert [ax.get_title() for ax in axes] == [title for title, _ in plots.CURVE_PANELS]
  drawn = {line.get_label() for ax in axes for line in ax.get_lines()}
  assert drawn == {"loss", "within", "across", "z"}
  panels = dict(plots.learning_curve_panels(_metrics()))
  keys = {key for lines in panels.values() for _, key in lines}
  assert keys == {"loss", "eval/unseen_grasps/knn_within", "eval/unseen_grasps/knn_across",
                  "eval/unseen_tools/knn_within", "eval/unseen_tools/knn_across",
                  "eval/unseen_grasps/retrieval_R@1", "eval/unseen_grasps/mixing_z"}
  assert not any("gallery_size" in k for k in keys)  # Constant series are left out.


def test_the_loss_alone_when_no_curves_were_logged(monkeypatch, tmp_path):
  axes = _saved_axes(monkeypatch, _metrics(eval_keys=()), tmp_path)
  assert len(axes) == 1 and axes[0].get_title().startswith("training loss")


def test_panels_that_were_logged_only(monkeypatch, tmp_path):
  """A run with the retrieval evaluator alone: the loss and R@1 (from retrieval/z_R@1)."""
  axes = _saved_axes(monkeypatch, _metrics(eval_keys=("retrieval/z_R@1", "retrieval/h_R@1")),
                     tmp_path)
  assert [ax.get_title() for ax in axes] == [plots.CURVE_PANELS[0][0], plots.CURVE_PANELS[3][0]]
  assert plots.learning_curves([{"step": 1, "eval/retrieval/z_R@1": 1.0}],
                               str(tmp_path / "none.png")) is None


def test_the_accuracy_bars_legend_covers_no_bar(monkeypatch, tmp_path):
  """Six series near 95 % in every group: the legend still lies clear of every bar."""
  figures = []
  real = plots.io_util.save_figure
  monkeypatch.setattr(plots.io_util, "save_figure",
                      lambda fig, path, **kw: (figures.append(fig), real(fig, path, **kw))[1])
  kinds = [key for _, key, _ in plots.ACCURACY_GROUPS]
  series = {f"batch {b}": {**{k: (95.0, 2.0, 3) for k in kinds},
                           "unseen_grasps/chance": (11.1, 0.0, 3),
                           "unseen_tools/chance": (33.3, 0.0, 3)}
            for b in (16, 32, 64, 128, 256, 512)}
  plots.grouped_accuracy_bars(series, str(tmp_path / "bars.png"), "bars")
  fig = figures[0]
  canvas = backend_agg.FigureCanvasAgg(fig)
  canvas.draw()
  renderer = canvas.get_renderer()
  ax = fig.axes[0]
  legend = ax.get_legend().get_window_extent(renderer)
  bars = [patch.get_window_extent(renderer) for patch in ax.patches]
  assert len(bars) == 6 * len(kinds)
  assert not any(legend.overlaps(bar) for bar in bars)
  assert legend.x1 <= fig.bbox.x1  # ... and inside the saved figure.
