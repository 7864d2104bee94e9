"""Paper-format tables (Markdown and LaTeX) from result dicts; pure string formatting.

Inputs are keyed method -> setting -> result, settings being 'unseen_grasps'
and 'unseen_tools':
  * classification: the dict of `classification_directions` (evaluators/linear_probe.py)
    ('within' and 'across' accuracies as fractions, 'chance_uniform').
  * pose: the dict of `pose_directions` (evaluators/pose.py) ('within'/'across' ->
    axis -> {'mean', 'std'}, plus 'theta_within_5' / 'theta_within_10').
Accuracies print as top-1 % with one decimal, pose cells as `mean ± std`
with two. The paper's own numbers (docs/paper_settings.md §3 chart readings and the
paper's pose tables) can be appended as rows labelled "(paper)".
The LaTeX follows the paper: booktabs inside tabularx with centred `Y`
columns, which need \\usepackage{tabularx,booktabs} and
\\newcolumntype{Y}{>{\\centering\\arraybackslash}X}.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from data_prep import pose as pose_lib
from data_prep import sensors as sensors_lib

SETTINGS = ('unseen_grasps', 'unseen_tools')
SETTING_TITLES = {'unseen_grasps': 'Unseen Grasps', 'unseen_tools': 'Unseen Tools'}
SECTIONS = (('within', 'Generalization Within Sensor'), ('across', 'Generalization Across Sensors'))
POSE_AXES = pose_lib.POSE_FIELDS
LATEX_PREAMBLE = ('% Needs \\usepackage{tabularx,booktabs} and '
                  '\\newcolumntype{Y}{>{\\centering\\arraybackslash}X}')

# Top-1 % read off the authors' chart (docs/paper_settings.md §3).
PAPER_CLASSIFICATION = {
    'CTTP': {'unseen_grasps': (93.0, 85.0), 'unseen_tools': (99.5, 94.0)},
    'T3 Pose PT': {'unseen_grasps': (89.0, 12.0), 'unseen_tools': (88.0, 33.0)},
    'T3 PT': {'unseen_grasps': (84.0, 9.0), 'unseen_tools': (88.0, 20.0)},
    'ImageNet PT': {'unseen_grasps': (86.0, 17.0), 'unseen_tools': (97.0, 33.0)},
    'ResNet RI': {'unseen_grasps': (47.0, 20.0), 'unseen_tools': (78.0, 39.0)},
}

# The paper's Tables I and II: (mean, std) for y (mm), z (mm), theta (deg).
PAPER_POSE = {
    'unseen_grasps': {
        'within': {
            'CTTP': ((-0.01, 0.21), (0.02, 0.31), (0.03, 0.56)),
            'T3 Class PT': ((-0.01, 0.73), (0.01, 0.71), (-0.04, 2.81)),
            'T3 PT': ((-0.0, 0.42), (0.02, 0.38), (-0.14, 2.42)),
            'ImageNet PT': ((-0.0, 0.72), (0.01, 0.72), (-0.26, 3.51)),
            'ResNet RI': ((-0.12, 1.41), (0.06, 1.18), (-1.69, 10.47)),
        },
        'across': {
            'CTTP': ((-0.03, 1.79), (0.12, 3.32), (0.25, 4.39)),
            'T3 Class PT': ((-0.25, 4.38), (0.82, 3.6), (-4.22, 18.78)),
            'T3 PT': ((-10.26, 15.81), (-4.66, 5.34), (-33.87, 38.87)),
            'ImageNet PT': ((-4.67, 6.15), (-5.2, 4.97), (5.85, 23.64)),
            'ResNet RI': ((-0.36, 3.16), (-4.9, 4.97), (-2.8, 15.27)),
        },
    },
    'unseen_tools': {
        'within': {
            'CTTP': ((0.01, 0.24), (0.0, 0.09), (-0.01, 0.34)),
            'T3 Class PT': ((0.04, 1.02), (0.01, 0.65), (-0.1, 3.13)),
            'T3 PT': ((-0.02, 0.59), (-0.01, 0.28), (-0.03, 2.34)),
            'ImageNet PT': ((-0.02, 0.86), (0.01, 0.59), (-0.1, 2.5)),
            'ResNet RI': ((0.08, 1.2), (0.04, 0.57), (0.23, 5.85)),
        },
        'across': {
            'CTTP': ((0.23, 2.79), (-0.17, 2.41), (-0.01, 4.39)),
            'T3 Class PT': ((-0.95, 5.71), (0.45, 3.57), (-2.67, 18.47)),
            'T3 PT': ((1.8, 14.12), (-2.52, 5.76), (19.04, 27.54)),
            'ImageNet PT': ((0.3, 3.34), (-2.05, 3.44), (-1.84, 21.82)),
            'ResNet RI': ((2.1, 5.35), (-5.27, 6.83), (1.68, 22.79)),
        },
    },
}

_MISSING = {'markdown': '–', 'latex': '--'}


_LATEX_SPECIAL = {'\\': r'\textbackslash{}', '&': r'\&', '%': r'\%', '$': r'\$', '#': r'\#',
                  '_': r'\_', '{': r'\{', '}': r'\}', '~': r'\textasciitilde{}',
                  '^': r'\textasciicircum{}'}


def latex_escape(text: str) -> str:
  return ''.join(_LATEX_SPECIAL.get(c, c) for c in text)  # One pass: no double escaping.


def _row(cells: Sequence[str], fmt: str) -> str:
  if fmt == 'markdown':
    return '| ' + ' | '.join(cells) + ' |'
  return ' & '.join(cells) + r' \\'


def _name(method: str, fmt: str) -> str:
  return method if fmt == 'markdown' else latex_escape(method)


def _check_fmt(fmt: str) -> None:
  if fmt not in _MISSING:
    raise ValueError(f"fmt must be 'markdown' or 'latex', got {fmt!r}")


# ---- (a) Classification chart data ----

def _display_name(key: str, result) -> str:
  """A row's method name: result['method'] where the key also names a variant."""
  return result.get('method', key) if hasattr(result, 'get') else key


def classification_rows(results: Mapping[str, Mapping[str, Mapping]], *, paper: bool = False,
                        chance: bool = True) -> list[tuple[str, str, list[float | None]]]:
  """[(group, label, [grasps within, grasps across, tools within, tools across] in %)].

  group is 'ours', 'chance' (1/C, from the results) or 'paper'. None marks a
  missing setting. This is the data behind the paper's bar chart.
  """
  rows = []
  for method, by_setting in results.items():
    values = []
    for setting in SETTINGS:
      r = by_setting.get(setting)
      values += [None, None] if r is None else [100 * r['within'], 100 * r['across']]
    rows.append(('ours', method, values))
  if chance:
    values = []
    for setting in SETTINGS:
      found = [r[setting]['chance_uniform'] for r in results.values()
               if setting in r and 'chance_uniform' in r[setting]]
      values += [100 * found[0]] * 2 if found else [None, None]
    if any(v is not None for v in values):
      rows.append(('chance', 'Chance (1/C)', values))
    present = []  # A split that lacks some of the trained classes: chance over those it has.
    for setting in SETTINGS:
      found = [r[setting]['chance_present'] for r in results.values()
               if setting in r and 'chance_present' in r[setting]]
      present += [100 * found[0]] * 2 if found else [None, None]
    if any(p is not None and v is not None and abs(p - v) > 1e-9
           for p, v in zip(present, values)):
      rows.append(('chance', 'Chance (1/C, classes in the test split)', present))
  if paper:
    rows += [('paper', f'{m} (paper)', [*v['unseen_grasps'], *v['unseen_tools']])
             for m, v in PAPER_CLASSIFICATION.items()]
  return rows


def _intervals(result: Mapping) -> list[tuple[float, float] | None]:
  """The 95% intervals (in %) beside classification_rows' values; None where absent."""
  out = []
  for setting in SETTINGS:
    r = result.get(setting) or {}
    for kind in ('within', 'across'):
      ci = r.get(f'{kind}_ci95')
      out.append(None if ci is None else (100 * ci[0], 100 * ci[1]))
  return out


# Marks a mean of directions in which a probe predicted one class for every test row.
# The directions each mean is over: within, then across, of the paper's two sensors.
_PAPER_DIRECTIONS = sensors_lib.direction_labels(sensors_lib.TOUCH2TOUCH)
_COLLAPSED = {'markdown': ' (one class predicted)', 'latex': r'$^\dagger$'}


def _collapsed(result: Mapping) -> list[bool]:
  """Per cell (classification_rows' order): does a direction of its mean predict one class?"""
  out = []
  for setting in SETTINGS:
    r = result.get(setting) or {}
    for pair in _PAPER_DIRECTIONS.values():
      out.append(any(isinstance(r.get(d), Mapping) and r[d].get('predicted_classes') == 1
                     for d in pair))
  return out


def _accuracy_cell(value: float | None, ci, fmt: str) -> str:
  if value is None:
    return _MISSING[fmt]
  if ci is None:
    return f'{value:.1f}'
  if fmt == 'markdown':
    return f'{value:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]'
  return f'{value:.1f} {{\\scriptsize [{ci[0]:.1f}, {ci[1]:.1f}]}}'


def classification_table(results: Mapping[str, Mapping[str, Mapping]], fmt: str = 'markdown', *,
                         paper: bool = False, chance: bool = True,
                         caption: str = r'Tool classification, top-1 accuracy (\%)',
                         label: str = 'tab:classification') -> str:
  """Rows = methods, then chance, then the paper's; columns = unseen grasps
  within/across, unseen tools within/across (top-1 %), each with its 95%
  bootstrap interval where the results have one (`within_ci95`). A result
  with 'bn_stats' adds a BatchNorm-statistics column, and its 'method' (when
  given) is the name shown, so a method can have one row per variant.
  caption is LaTeX."""
  _check_fmt(fmt)
  rows = classification_rows(results, paper=paper, chance=chance)
  with_bn = any('bn_stats' in r for r in results.values())
  body = []
  for group, key, values in rows:
    result = results.get(key, {}) if group == 'ours' else {}
    cis = _intervals(result) if result else [None] * 4
    bn = [str(result.get('bn_stats', _MISSING[fmt]))] if with_bn else []
    cells = [_accuracy_cell(v, ci, fmt) + (_COLLAPSED[fmt] if c else '')
             for v, ci, c in zip(values, cis, _collapsed(result) if result else [False] * 4)]
    body.append((group, _row([_name(_display_name(key, result), fmt)] + bn + cells, fmt)))
  if fmt == 'markdown':
    header = ['Method'] + (['BN statistics'] if with_bn else []) + [
        'Unseen grasps: within', 'Unseen grasps: across', 'Unseen tools: within',
        'Unseen tools: across']
    rule = '|---|' + ('---|' if with_bn else '') + '---:|---:|---:|---:|'
    return '\n'.join([_row(header, fmt), rule, *(r for _, r in body)]) + '\n'
  first = 2 + with_bn  # The first accuracy column.
  lines = [LATEX_PREAMBLE, r'\begin{table}[h]', r'\begin{center}', rf'\caption{{{caption}}}',
           rf'\label{{{label}}}',
           rf'\begin{{tabularx}}{{\columnwidth}}{{r {"l " if with_bn else ""}*{{4}}{{Y}}}}\toprule',
           ' &' * with_bn + r' & \multicolumn{2}{c}{\textbf{Unseen Grasps}} & '
           r'\multicolumn{2}{c}{\textbf{Unseen Tools}} \\',
           rf'\cmidrule(lr){{{first}-{first + 1}}} \cmidrule(lr){{{first + 2}-{first + 3}}}',
           r'\textbf{Method} & ' + ('BN & ' if with_bn else '') + r'Within & Across & Within & Across \\']
  previous = None
  for group, row in body:
    if group != previous:  # A rule between ours, chance and the paper's rows.
      lines.append(r'\midrule')
      previous = group
    lines.append(row)
  lines += [r'\bottomrule', r'\end{tabularx}', r'\end{center}', r'\end{table}']
  return '\n'.join(lines) + '\n'


# ---- (b) Pose tables ----

def _pm(mean: float, std: float, fmt: str, bold: bool, mean_ci=None) -> str:
  """`mean ± std`; in Markdown, the 95% interval of the mean follows where known."""
  if fmt == 'markdown':
    text = f'{mean:.2f} ± {std:.2f}'
    text = f'**{text}**' if bold else text
    return text if mean_ci is None else f'{text} [{mean_ci[0]:.2f}, {mean_ci[1]:.2f}]'
  text = f'{mean:.2f} \\pm {std:.2f}'
  return f'$\\mathbf{{{text}}}$' if bold else f'${text}$'


def _share(value: float | None, fmt: str) -> str:
  return _MISSING[fmt] if value is None else f'{100 * value:.1f}'


def _pose_rows(results, setting, section, fmt, bold, theta_within, paper):
  with_bn = any('bn_stats' in r for r in results.values())
  rows = []
  for method, by_setting in results.items():
    r = by_setting.get(setting)
    if r is None:
      continue
    stats = r[section]
    cis = stats.get('ci95', {})
    cells = [_pm(stats[a]['mean'], stats[a]['std'], fmt, method == bold,
                 cis.get(a, {}).get('mean')) for a in POSE_AXES]
    if theta_within:
      cells += [_share(stats.get('theta_within_5'), fmt), _share(stats.get('theta_within_10'), fmt)]
    bn = [str(by_setting.get('bn_stats', _MISSING[fmt]))] if with_bn else []
    rows.append(_row([_name(_display_name(method, by_setting), fmt)] + bn + cells, fmt))
  if paper:
    if fmt == 'latex' and rows:
      rows.append(r'\addlinespace')
    for method, axes in PAPER_POSE[setting][section].items():
      cells = ([_MISSING[fmt]] if with_bn else []) + [_pm(m, s, fmt, False) for m, s in axes]
      if theta_within:
        cells += [_MISSING[fmt]] * 2
      rows.append(_row([_name(f'{method} (paper)', fmt)] + cells, fmt))
  return rows


def pose_table(results: Mapping[str, Mapping[str, Mapping]], setting: str = 'unseen_grasps',
               fmt: str = 'latex', *, bold: str | None = None, theta_within: bool = False,
               paper: bool = False, caption: str | None = None, label: str | None = None) -> str:
  """The paper's pose table for one setting: Within / Across sections, a
  `mean ± std` cell per method for y (mm), z (mm), theta (deg).

  bold: a method whose cells are bold (the paper bolds CTTP). theta_within
  adds the shares (%) of |theta error| <= 5 and <= 10 degrees, columns the
  paper's table does not have.
  """
  _check_fmt(fmt)
  if setting not in SETTINGS:
    raise ValueError(f'setting must be one of {SETTINGS}, got {setting!r}')
  title = SETTING_TITLES[setting]
  sections = [(t, _pose_rows(results, setting, s, fmt, bold, theta_within, paper))
              for s, t in SECTIONS]
  if fmt == 'markdown':
    with_bn = any('bn_stats' in r for r in results.values())
    header = ['Method'] + (['BN statistics'] if with_bn else []) + [
        'y error (mm)', 'z error (mm)', 'θ error (°)']
    header += ['θ within 5° (%)', 'θ within 10° (%)'] if theta_within else []
    blank = [''] * (len(header) - 1)
    lines = [f'In-hand pose estimation errors for {title} (signed error, mean ± std)', '',
             _row(header, fmt), '|---|' + ':-:|' * (len(header) - 1)]
    for section_title, rows in sections:
      lines += [_row([f'**{section_title}**'] + blank, fmt), *rows]
    return '\n'.join(lines) + '\n'
  with_bn = any('bn_stats' in r for r in results.values())
  num_cols = 4 + 2 * theta_within + with_bn
  header = [r'\textbf{Method}'] + (['BN'] if with_bn else []) + [r'$y$ Error (mm)', r'$z$ Error (mm)', r'$\theta$ Error ($^{\circ}$)']
  header += [r'$\theta$ within $5^{\circ}$ (\%)', r'$\theta$ within $10^{\circ}$ (\%)'] if theta_within else []
  caption = caption or f'In-Hand Pose Estimation Errors for {title}'
  label = label or f'tab:ihp_{setting}'
  lines = [LATEX_PREAMBLE, r'\begin{table}[h]', r'\begin{center}', rf'\caption{{{caption}}}',
           rf'\label{{{label}}}',
           rf'\begin{{tabularx}}{{\columnwidth}}{{r *{{{num_cols - 1}}}{{Y}}}}\toprule',
           _row(header, fmt)]
  for section_title, rows in sections:
    lines += [r'\midrule', rf'\multicolumn{{{num_cols}}}{{c}}{{\textbf{{{section_title}}}}} \\',
              r'\midrule', *rows]
  lines += [r'\bottomrule', r'\end{tabularx}', r'\end{center}', r'\end{table}']
  return '\n'.join(lines) + '\n'


def all_tables(classification: Mapping[str, Mapping[str, Mapping]] | None = None,
               pose: Mapping[str, Mapping[str, Mapping]] | None = None, *,
               paper: bool = True, bold: str | None = None) -> dict[str, str]:
  """Every table in both formats, keyed like 'classification.md', 'pose_unseen_tools.tex'."""
  out: dict[str, Any] = {}
  if classification:
    out['classification.md'] = classification_table(classification, 'markdown', paper=paper)
    out['classification.tex'] = classification_table(classification, 'latex', paper=paper)
  for setting in SETTINGS if pose else ():
    if any(setting in r for r in pose.values()):
      out[f'pose_{setting}.md'] = pose_table(pose, setting, 'markdown', bold=bold,
                                             theta_within=True, paper=paper)
      out[f'pose_{setting}.tex'] = pose_table(pose, setting, 'latex', bold=bold, paper=paper)
  return out
