"""The grasp bootstrap against explicit loops written here: draw grasps, gather
their rows, compute the statistic on the gathered rows, take percentiles."""

import numpy as np
import pytest

from cttp_jax.evaluation import bootstrap

B = 200  # Resamples; the reference loops are slow in pure Python.


def _grasps(rng, num_tools=3, per_tool=7):
  """Rows of a test split: each grasp has two fingers, rows shuffled."""
  tool = np.repeat(np.arange(num_tools), 2 * per_tool)
  grasp_id = np.tile(np.repeat(np.arange(per_tool), 2), num_tools) + 100 * (tool == 1)
  finger = np.tile([0, 1], num_tools * per_tool)
  order = rng.permutation(len(tool))
  return tool[order], grasp_id[order], finger[order]


def _reference_draws(tool, grasp_id, num_samples, seed):
  """Per resample, the rows of the drawn grasps, by an explicit loop. Grasps are
  numbered in sorted (tool, grasp_id) order, as the module documents."""
  keys = sorted({(int(t), int(g)) for t, g in zip(tool, grasp_id)})
  draws = np.random.default_rng(seed).integers(len(keys), size=(num_samples, len(keys)))
  samples = []
  for row in draws:
    rows = []
    for code in row:
      t, g = keys[code]
      rows.extend(i for i in range(len(tool)) if tool[i] == t and grasp_id[i] == g)
    samples.append(np.array(rows))
  return samples


def _percentiles(values):
  values = np.sort(np.asarray(values))
  # Linear interpolation between order statistics, written out.
  out = []
  for q in (2.5, 97.5):
    pos = q / 100 * (len(values) - 1)
    lo = int(np.floor(pos))
    hi = min(lo + 1, len(values) - 1)
    out.append(values[lo] + (pos - lo) * (values[hi] - values[lo]))
  return out


def test_accuracy_interval_matches_loop():
  rng = np.random.default_rng(0)
  tool, grasp_id, _ = _grasps(rng)
  correct = rng.random(len(tool)) < 0.7
  got = bootstrap.accuracy_interval(correct, tool, grasp_id, num_samples=B, seed=5)
  ref = [np.mean(correct[rows]) for rows in _reference_draws(tool, grasp_id, B, 5)]
  np.testing.assert_allclose(got, _percentiles(ref), rtol=1e-12)
  assert got[0] < np.mean(correct) < got[1]
  assert bootstrap.accuracy_interval(correct, tool, grasp_id, num_samples=B, seed=5) == got
  assert not np.array_equal(bootstrap.row_weights(tool, grasp_id, B, seed=5),
                            bootstrap.row_weights(tool, grasp_id, B, seed=6))


def test_mean_of_directions_resamples_the_same_grasps():
  rng = np.random.default_rng(1)
  tool, grasp_id, _ = _grasps(rng)
  c_bb, c_gg = rng.random(len(tool)) < 0.9, rng.random(len(tool)) < 0.4
  got = bootstrap.mean_accuracy_interval([(c_bb, tool, grasp_id), (c_gg, tool, grasp_id)],
                                         num_samples=B, seed=2)
  ref = [0.5 * (np.mean(c_bb[rows]) + np.mean(c_gg[rows]))
         for rows in _reference_draws(tool, grasp_id, B, 2)]
  np.testing.assert_allclose(got, _percentiles(ref), rtol=1e-12)
  # Separate draws per direction (seeds 2 and 3) give another interval.
  indep = [0.5 * (a + b) for a, b in zip(
      [np.mean(c_bb[r]) for r in _reference_draws(tool, grasp_id, B, 2)],
      [np.mean(c_gg[r]) for r in _reference_draws(tool, grasp_id, B, 3)])]
  assert not np.allclose(got, _percentiles(indep))


def test_pose_intervals_match_loop_with_pooled_directions():
  rng = np.random.default_rng(2)
  tool, grasp_id, _ = _grasps(rng)
  err_bb = rng.normal(size=(len(tool), 3)) * [0.5, 1.0, 6.0]
  err_gg = rng.normal(size=(len(tool), 3)) * [1.0, 2.0, 9.0] + 1.0
  # 'within' pools both directions: a grasp brings its rows from both.
  err = np.concatenate([err_bb, err_gg])
  got = bootstrap.pose_intervals(err, np.r_[tool, tool], np.r_[grasp_id, grasp_id],
                                 num_samples=B, seed=4)
  draws = _reference_draws(tool, grasp_id, B, 4)
  for i, axis in enumerate(('y_mm', 'z_mm', 'theta_deg')):
    pooled = [np.concatenate([err_bb[rows, i], err_gg[rows, i]]) for rows in draws]
    np.testing.assert_allclose(got[axis]['mean'], _percentiles([e.mean() for e in pooled]),
                               rtol=1e-10)
    np.testing.assert_allclose(got[axis]['std'], _percentiles([e.std() for e in pooled]),
                               rtol=1e-10)
  for deg in (5, 10):
    within = [np.mean(np.abs(np.concatenate([err_bb[r, 2], err_gg[r, 2]])) <= deg) for r in draws]
    np.testing.assert_allclose(got[f'theta_within_{deg}'], _percentiles(within), rtol=1e-12)


def test_fingers_of_a_grasp_are_never_split():
  rng = np.random.default_rng(3)
  tool, grasp_id, finger = _grasps(rng)
  weights = bootstrap.row_weights(tool, grasp_id, num_samples=500, seed=0)
  assert weights.shape == (500, len(tool))
  for t, g in {(int(a), int(b)) for a, b in zip(tool, grasp_id)}:
    rows = np.flatnonzero((tool == t) & (grasp_id == g))
    assert len(rows) == 2 and set(finger[rows]) == {0, 1}
    # Both fingers are drawn equally often in every resample, zero included.
    np.testing.assert_array_equal(weights[:, rows[0]], weights[:, rows[1]])
  # Each resample draws as many grasps as there are (21), so 42 rows.
  np.testing.assert_array_equal(weights.sum(1), np.full(500, 42.0))
  assert (weights == 0).any() and (weights >= 2).any()  # With replacement.


def test_grasp_codes_and_errors():
  codes, n = bootstrap.grasp_codes([2, 0, 2, 0, 1], [5, 5, 5, 6, 5])
  assert n == 4 and codes.tolist() == [3, 0, 3, 1, 2]  # Sorted (tool, grasp) order.
  with pytest.raises(ValueError, match='one entry per row'):
    bootstrap.grasp_codes([0, 1], [0])
  with pytest.raises(ValueError, match='level'):
    bootstrap.percentile_interval([0.1, 0.2], level=95)
  with pytest.raises(ValueError, match='one entry per row'):
    bootstrap.accuracy_interval([True, False], [0, 0, 1], [0, 1, 2])
