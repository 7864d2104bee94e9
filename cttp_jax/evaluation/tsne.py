"""t-SNE of the sensors' embeddings, as in the paper's Fig. 5.

Two views of one 2-D map: points coloured by tool (are tools separated?) and
by sensor (do the sensors overlap?), each sensor in its registry colour and
marker (`SensorSpec.plot_style`: the Bubble and the GelSlim in Michigan maize
and blue like the paper), K sensors at once (`embed_sensors`,
`plot_tsne_sensors`). t-SNE runs on the pooled rows of all sensors so they
share one map; rows are a seeded subsample of at most `max_points` paired
rows, taking the same examples from each sensor. Raw features (no L2
normalisation) by default, like sklearn's TSNE on the encoder output; a 50-d
PCA first for speed.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
import numpy as np
from sklearn.decomposition import PCA  # pylint: disable=g-import-not-at-top
from sklearn.manifold import TSNE  # pylint: disable=g-import-not-at-top

from data_prep import sensors as sensors_lib
from cttp_jax.evaluation import metrics

# (colour, marker) of the sensors without a registry `plot_style`, in turn.
OTHER_STYLES = (('#75988D', 's'), ('#A5A508', 'D'), ('#702082', 'v'), ('#575294', 'P'))


def _plot_style(sensor: str) -> tuple[str, str] | None:
  spec = sensors_lib.REGISTRY.get(sensor)
  return spec.plot_style if spec else None


def sensor_styles(sensors: Sequence[str]) -> list[tuple[str, str]]:
  """(colour, marker) per sensor, distinct for the registry's styled sensors and
  len(OTHER_STYLES) more."""
  others = iter(OTHER_STYLES * len(sensors))
  return [_plot_style(s) or next(others) for s in sensors]


def embed_sensors(feats: Mapping[str, Mapping[str, Any]], key: str = 'h', *,
                  max_points: int = 1500, seed: int = 0, perplexity: float = 30.0,
                  pca_dim: int | None = 50, l2_normalize: bool = False,
                  max_iter: int = 1000) -> dict[str, Any]:
  """2-D t-SNE of K >= 1 sensors' pooled rows, {sensor: feats} paired across sensors:
  {'xy' [M, 2], 'sensor' (index into 'sensors'), 'sensors', 'tool', 'row'}."""
  sensors = list(feats)
  if not sensors:
    raise ValueError('t-SNE needs the features of at least one sensor, got none.')
  first = feats[sensors[0]]
  n = metrics.check_paired(first, first, key, (sensors[0], sensors[0]))  # Its key is there.
  for sensor in sensors[1:]:
    n = metrics.check_paired(first, feats[sensor], key, (sensors[0], sensor))
  rows = metrics.subsample_indices(n, max_points, seed)
  x = np.concatenate([np.asarray(feats[s][key])[rows] for s in sensors]).astype(np.float64)
  if l2_normalize:
    x = metrics.l2_normalize(x)
  if pca_dim is not None and x.shape[1] > pca_dim and len(x) > pca_dim:
    x = PCA(pca_dim, random_state=seed).fit_transform(x)
  # sklearn requires perplexity < n_samples; tiny test sets need a smaller one.
  perplexity = min(perplexity, max(1.0, (len(x) - 1) / 3))
  xy = TSNE(2, perplexity=perplexity, init='pca', learning_rate='auto',
            max_iter=max_iter, random_state=seed).fit_transform(x)
  tool = np.asarray(first['tool'])[rows] if 'tool' in first else np.zeros(len(rows))
  k = len(sensors)
  return {'xy': xy, 'sensor': np.repeat(np.arange(k), len(rows)), 'sensors': sensors,
          'tool': np.tile(tool, k), 'row': np.tile(rows, k)}


def _tool_colors(tools: Sequence[int]) -> dict[int, Any]:
  # tab20's dark shades first, then its light ones: up to 10 tools get 10
  # distinct hues, and the 12 real tools never put two shades of a hue side by side.
  palette = [plt.get_cmap('tab20')(i) for i in list(range(0, 20, 2)) + list(range(1, 20, 2))]
  return {t: palette[i % 20] for i, t in enumerate(sorted(tools))}


def _tool_label(tool: int, tool_names: Sequence[str] | None) -> str:
  if tool_names is not None and 0 <= tool < len(tool_names):
    return str(tool_names[tool])
  return f'tool {tool}'


def _scatter(ax_tool, ax_sensor, emb, tool_names, colors, point_size):
  order = np.random.default_rng(0).permutation(len(emb['xy']))  # No sensor drawn on top.
  xy, sensor, tool = emb['xy'][order], emb['sensor'][order], emb['tool'][order]
  styles = sensor_styles(emb.get('sensors', sensors_lib.TOUCH2TOUCH))
  for t, color in colors.items():
    mask = tool == t
    if mask.any():
      ax_tool.scatter(*xy[mask].T, s=point_size, color=color, label=_tool_label(int(t), tool_names),
                      linewidths=0)
  markers = np.array([marker for _, marker in styles])[sensor]
  for marker in dict.fromkeys(markers):  # One call per marker keeps the shuffled order within it.
    mask = markers == marker
    ax_sensor.scatter(*xy[mask].T, s=point_size, c=[styles[s][0] for s in sensor[mask]],
                      marker=marker, linewidths=0, alpha=0.7)
  for ax in (ax_tool, ax_sensor):
    ax.set_xticks([])
    ax.set_yticks([])


def _sensor_handles(sensors: Sequence[str]):
  return [plt.Line2D([], [], marker=m, linestyle='', color=c, markersize=6,
                     label=sensors_lib.title(s)) for s, (c, m) in zip(sensors, sensor_styles(sensors))]


def _save(fig, path: str) -> str:
  fig.savefig(path, dpi=120, bbox_inches='tight')
  plt.close(fig)
  return path


def plot_tsne_sensors(feats: Mapping[str, Mapping[str, Any]], path: str, *, key: str = 'h',
                      tool_names: Sequence[str] | None = None, title: str | None = None,
                      point_size: float = 6.0, **embed_kw) -> str:
  """PNG with two panels, coloured by tool and by sensor, of K sensors' features
  ({sensor: feats}); returns `path`."""
  emb = embed_sensors(feats, key, **embed_kw)
  colors = _tool_colors(np.unique(emb['tool']).tolist())
  fig, (ax_tool, ax_sensor) = plt.subplots(1, 2, figsize=(11, 5))
  _scatter(ax_tool, ax_sensor, emb, tool_names, colors, point_size)
  ax_tool.set_title('coloured by tool')
  ax_sensor.set_title('coloured by sensor')
  ax_tool.legend(loc='center left', bbox_to_anchor=(1.0, 0.5), fontsize=8, markerscale=2,
                 frameon=False)
  ax_sensor.legend(handles=_sensor_handles(emb['sensors']), loc='upper right', fontsize=9)
  if title:
    fig.suptitle(title)
  fig.tight_layout()
  return _save(fig, path)


def _panel_sensors(panel) -> tuple[str, Mapping[str, Mapping[str, Any]]]:
  """(title, {sensor: feats}) of a tsne_grid panel: (title, feats), or (title, *one per
  Touch2Touch sensor, in registry order)."""
  if len(panel) == 1 + len(sensors_lib.TOUCH2TOUCH):
    return panel[0], dict(zip(sensors_lib.TOUCH2TOUCH, panel[1:]))
  return panel[0], panel[1]


def tsne_grid(panels: Sequence[tuple], path: str, *, key: str = 'h',
              tool_names: Sequence[str] | None = None, point_size: float = 4.0,
              **embed_kw) -> str:
  """One column per panel, (title, {sensor: feats}) or (title, bubble_feats,
  gelslim_feats), e.g. per model or batch size; top row coloured by tool, bottom row by
  sensor, shared legends. Returns `path`."""
  panels = [_panel_sensors(p) for p in panels]
  embs = [embed_sensors(feats, key, **embed_kw) for _, feats in panels]
  tools = sorted(set(np.concatenate([e['tool'] for e in embs]).tolist()))
  colors = _tool_colors(tools)
  cols = len(panels)
  fig, axes = plt.subplots(2, cols, figsize=(3.2 * cols + 2.4, 6.4), squeeze=False)
  for c, ((title, _), emb) in enumerate(zip(panels, embs)):
    _scatter(axes[0, c], axes[1, c], emb, tool_names, colors, point_size)
    axes[0, c].set_title(title)
  axes[0, 0].set_ylabel('by tool')
  axes[1, 0].set_ylabel('by sensor')
  handles = [plt.Line2D([], [], marker='o', linestyle='', color=colors[t], markersize=6,
                        label=_tool_label(int(t), tool_names)) for t in tools]
  axes[0, -1].legend(handles=handles, loc='center left', bbox_to_anchor=(1.0, 0.5), fontsize=8,
                     frameon=False)
  sensors = list(dict.fromkeys(s for e in embs for s in e['sensors']))
  axes[1, -1].legend(handles=_sensor_handles(sensors), loc='center left',
                     bbox_to_anchor=(1.0, 0.5), fontsize=9, frameon=False)
  fig.tight_layout()
  return _save(fig, path)
