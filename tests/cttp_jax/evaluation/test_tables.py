"""Paper-format tables from small hand-written result dicts, checked against
exact expected lines."""

import pytest

from cttp_jax.evaluation import tables

CLASSIFICATION = {
    'CTTP': {'unseen_grasps': {'within': 0.9312, 'across': 0.8449, 'chance_uniform': 1 / 9},
             'unseen_tools': {'within': 0.995, 'across': 0.94, 'chance_uniform': 1 / 3}},
    'ResNet_RI': {'unseen_grasps': {'within': 0.47, 'across': 0.2, 'chance_uniform': 1 / 9}},
}


def _axes(y, z, theta, w5=None, w10=None):
  out = {'y_mm': {'mean': y[0], 'std': y[1]}, 'z_mm': {'mean': z[0], 'std': z[1]},
         'theta_deg': {'mean': theta[0], 'std': theta[1]}}
  if w5 is not None:
    out.update(theta_within_5=w5, theta_within_10=w10)
  return out


POSE = {
    'CTTP': {'unseen_grasps': {
        'within': _axes((-0.0123, 0.214), (0.02, 0.306), (0.03, 0.556), 0.991, 1.0),
        'across': _axes((-0.03, 1.79), (0.12, 3.32), (0.25, 4.39), 0.7, 0.9)}},
    'T3 PT': {'unseen_grasps': {
        'within': _axes((0.0, 0.42), (0.02, 0.38), (-0.14, 2.42)),
        'across': _axes((-10.26, 15.81), (-4.66, 5.34), (-33.87, 38.87))}},
}


def test_classification_markdown():
  md = tables.classification_table(CLASSIFICATION, 'markdown', paper=True).splitlines()
  assert md[0] == ('| Method | Unseen grasps: within | Unseen grasps: across | '
                   'Unseen tools: within | Unseen tools: across |')
  assert md[2] == '| CTTP | 93.1 | 84.5 | 99.5 | 94.0 |'  # 93.12 %, 84.49 %.
  assert md[3] == '| ResNet_RI | 47.0 | 20.0 | – | – |'  # No unseen-tools result.
  assert md[4] == '| Chance (1/C) | 11.1 | 11.1 | 33.3 | 33.3 |'
  assert md[5] == '| CTTP (paper) | 93.0 | 85.0 | 99.5 | 94.0 |'
  assert md[-1] == '| ResNet RI (paper) | 47.0 | 20.0 | 78.0 | 39.0 |'
  assert len(md) == 2 + 2 + 1 + 5
  no_paper = tables.classification_table(CLASSIFICATION, 'markdown', chance=False)
  assert 'paper' not in no_paper and 'Chance' not in no_paper


def test_classification_latex():
  tex = tables.classification_table(CLASSIFICATION, 'latex', paper=True).splitlines()
  assert r'\caption{Tool classification, top-1 accuracy (\%)}' in tex
  assert r'\begin{tabularx}{\columnwidth}{r *{4}{Y}}\toprule' in tex
  assert r'CTTP & 93.1 & 84.5 & 99.5 & 94.0 \\' in tex
  assert r'ResNet\_RI & 47.0 & 20.0 & -- & -- \\' in tex  # Escaped underscore.
  # Rules separate ours, chance and the paper's rows.
  i = tex.index(r'Chance (1/C) & 11.1 & 11.1 & 33.3 & 33.3 \\')
  assert tex[i - 1] == r'\midrule' and tex[i + 1] == r'\midrule'
  assert tex[i + 2] == r'CTTP (paper) & 93.0 & 85.0 & 99.5 & 94.0 \\'
  assert tex[-4:] == [r'\bottomrule', r'\end{tabularx}', r'\end{center}', r'\end{table}']


def test_classification_rows_are_chart_data():
  rows = tables.classification_rows(CLASSIFICATION)
  assert rows[0][:2] == ('ours', 'CTTP')
  assert rows[0][2] == pytest.approx([93.12, 84.49, 99.5, 94.0])
  assert rows[1][2][:2] == pytest.approx([47.0, 20.0]) and rows[1][2][2:] == [None, None]
  assert rows[-1][:2] == ('chance', 'Chance (1/C)')


def test_pose_latex_matches_paper_layout():
  tex = tables.pose_table(POSE, 'unseen_grasps', 'latex', bold='CTTP').splitlines()
  expected_start = [
      r'\caption{In-Hand Pose Estimation Errors for Unseen Grasps}',
      r'\label{tab:ihp_unseen_grasps}',
      r'\begin{tabularx}{\columnwidth}{r *{3}{Y}}\toprule',
      r'\textbf{Method} & $y$ Error (mm) & $z$ Error (mm) & $\theta$ Error ($^{\circ}$) \\',
      r'\midrule',
      r'\multicolumn{4}{c}{\textbf{Generalization Within Sensor}} \\',
      r'\midrule',
      # -0.0123 -> -0.01, 0.214 -> 0.21, 0.306 -> 0.31, 0.556 -> 0.56; bold as the paper bolds CTTP.
      r'CTTP & $\mathbf{-0.01 \pm 0.21}$ & $\mathbf{0.02 \pm 0.31}$ & $\mathbf{0.03 \pm 0.56}$ \\',
      r'T3 PT & $0.00 \pm 0.42$ & $0.02 \pm 0.38$ & $-0.14 \pm 2.42$ \\',
      r'\midrule',
      r'\multicolumn{4}{c}{\textbf{Generalization Across Sensors}} \\',
      r'\midrule',
      r'CTTP & $\mathbf{-0.03 \pm 1.79}$ & $\mathbf{0.12 \pm 3.32}$ & $\mathbf{0.25 \pm 4.39}$ \\',
      r'T3 PT & $-10.26 \pm 15.81$ & $-4.66 \pm 5.34$ & $-33.87 \pm 38.87$ \\',
      r'\bottomrule',
  ]
  start = tex.index(expected_start[0])
  assert tex[start:start + len(expected_start)] == expected_start
  assert tex[0].startswith('% Needs') and tex[1] == r'\begin{table}[h]'


def test_pose_markdown_with_theta_shares_and_paper_rows():
  md = tables.pose_table(POSE, 'unseen_grasps', 'markdown', theta_within=True,
                         paper=True).splitlines()
  assert md[2] == ('| Method | y error (mm) | z error (mm) | θ error (°) | θ within 5° (%) | '
                   'θ within 10° (%) |')
  assert md[4] == '| **Generalization Within Sensor** |  |  |  |  |  |'
  assert md[5] == '| CTTP | -0.01 ± 0.21 | 0.02 ± 0.31 | 0.03 ± 0.56 | 99.1 | 100.0 |'
  assert md[6] == '| T3 PT | 0.00 ± 0.42 | 0.02 ± 0.38 | -0.14 ± 2.42 | – | – |'  # No shares given.
  assert md[7] == '| CTTP (paper) | -0.01 ± 0.21 | 0.02 ± 0.31 | 0.03 ± 0.56 | – | – |'
  across = md.index('| **Generalization Across Sensors** |  |  |  |  |  |')
  assert md[across + 1] == '| CTTP | -0.03 ± 1.79 | 0.12 ± 3.32 | 0.25 ± 4.39 | 70.0 | 90.0 |'
  # The paper's unseen-tools table, for the other setting.
  tools = tables.pose_table({}, 'unseen_tools', 'markdown', paper=True)
  assert '| CTTP (paper) | 0.23 ± 2.79 | -0.17 ± 2.41 | -0.01 ± 4.39 |' in tools


def test_bad_arguments_and_all_tables():
  with pytest.raises(ValueError, match='fmt'):
    tables.classification_table(CLASSIFICATION, 'html')
  with pytest.raises(ValueError, match='setting'):
    tables.pose_table(POSE, 'unseen_objects')
  out = tables.all_tables(CLASSIFICATION, POSE, bold='CTTP')
  assert sorted(out) == ['classification.md', 'classification.tex', 'pose_unseen_grasps.md',
                         'pose_unseen_grasps.tex']
  assert tables.latex_escape(r'a_b & 50% {x}') == r'a\_b \& 50\% \{x\}'


def test_classification_table_with_intervals_and_bn_statistics():
  r = {s: {'within': 0.5, 'across': 0.25, 'within_ci95': [0.4, 0.6], 'across_ci95': [0.2, 0.3],
           'chance_uniform': 0.1} for s in ('unseen_grasps', 'unseen_tools')}
  results = {'CTTP': {**r, 'method': 'CTTP', 'bn_stats': 'per_sensor'},
             'CTTP (shared BN)': {**r, 'method': 'CTTP', 'bn_stats': 'shared'}}
  md = tables.classification_table(results, 'markdown').splitlines()
  assert md[0] == ('| Method | BN statistics | Unseen grasps: within | Unseen grasps: across | '
                   'Unseen tools: within | Unseen tools: across |')
  assert md[2] == '| CTTP | per_sensor | 50.0 [40.0, 60.0] | 25.0 [20.0, 30.0] | 50.0 [40.0, 60.0] | 25.0 [20.0, 30.0] |'
  assert md[3].startswith('| CTTP | shared | 50.0 [40.0, 60.0]')
  assert md[4] == '| Chance (1/C) | – | 10.0 | 10.0 | 10.0 | 10.0 |'
  tex = tables.classification_table(results, 'latex')
  assert r'\textbf{Method} & BN & Within' in tex and r'50.0 {\scriptsize [40.0, 60.0]}' in tex
  assert r'\cmidrule(lr){3-4} \cmidrule(lr){5-6}' in tex


def test_the_console_line_gives_chance_over_the_tools_the_split_holds():
  from cttp_jax.evaluation import evaluate  # pylint: disable=g-import-not-at-top
  cell = lambda present: {"within": 0.4, "across": 0.2, "chance_uniform": 1 / 9,
                          "num_classes": 9, "test_classes": present, "chance_present": 1 / present}
  line = evaluate.summary_line({"classification": {"unseen_grasps": cell(7),
                                                   "unseen_tools": cell(9)}})
  assert "(chance 11.1%, 14.3% over the 7 of 9 tools the test split holds)" in line
  full = evaluate.summary_line({"classification": {"unseen_grasps": cell(9), "unseen_tools": cell(9)}})
  assert "(chance 11.1%);" in full and "over the" not in full
