"""Probes, pose heads and the insertion proxy on synthetic features.

Shapes are shared across tests so each jitted epoch compiles once per file.
"""

import inspect

import numpy as np
import pytest

from cttp_jax.evaluation import bootstrap, insertion, probes
from cttp_jax.evaluation.evaluators import linear_probe as linear_probe_eval
from cttp_jax.evaluation.evaluators import pose as pose_eval
from cttp_jax.models.heads import MLPHead


# The paper's four directions, written out (not the code's own list).
DIRECTIONS = {"B->B": ("bubble", "bubble"), "G->G": ("gelslim", "gelslim"),
              "B->G": ("bubble", "gelslim"), "G->B": ("gelslim", "bubble")}


def _two_sensors(fn, train_b, train_g, test_b, test_g, **kw):
  """fn (probes.*_directions) on the paper's two sensors."""
  return fn({"bubble": train_b, "gelslim": train_g}, {"bubble": test_b, "gelslim": test_g}, **kw)


D = 8


def _blobs(labels, rng, scale=4.0, means=None):
  means = scale * rng.normal(size=(int(labels.max()) + 1, D)) if means is None else means
  return (means[labels] + rng.normal(size=(len(labels), D))).astype(np.float32)


def _feats(h, tool, pose=None):
  n = len(h)
  return {'h': h, 'tool': np.asarray(tool, np.int32), 'finger': np.arange(n, dtype=np.int32) % 2,
          'grasp_id': np.arange(n, dtype=np.int32),
          'pose': np.zeros((n, 3), np.float32) if pose is None else pose}


# ---- The trainer against a numpy Adam written out here ----

def _numpy_adam_linear(x, target, kind, w, b, lr, batch_size, epochs, seed):
  """Full-batch-by-batch Adam (b1 .9, b2 .999, eps 1e-8) on a linear layer, float64."""
  x, w, b = (np.asarray(a, np.float64) for a in (x, w, b))
  state = [np.zeros_like(w), np.zeros_like(w), np.zeros_like(b), np.zeros_like(b)]
  rng, t = np.random.default_rng(seed), 0
  for _ in range(epochs):
    perm = rng.permutation(len(x))
    for start in range(0, len(x), batch_size):  # Last batch partial, as torch's drop_last=False.
      rows = perm[start:start + batch_size]
      out = x[rows] @ w + b
      if kind == 'xent':
        p = np.exp(out - out.max(1, keepdims=True))
        p /= p.sum(1, keepdims=True)
        p[np.arange(len(rows)), target[rows]] -= 1.0
        dout = p / len(rows)
      else:
        dout = 2.0 * (out - target[rows]) / (len(rows) * out.shape[1])
      t += 1
      new = []
      for param, grad, (m, v) in ((w, x[rows].T @ dout, state[:2]), (b, dout.sum(0), state[2:])):
        m = 0.9 * m + 0.1 * grad
        v = 0.999 * v + 0.001 * grad ** 2
        param = param - lr * (m / (1 - 0.9 ** t)) / (np.sqrt(v / (1 - 0.999 ** t)) + 1e-8)
        new.append((param, m, v))
      (w, *state[:2]), (b, *state[2:]) = new
  return w, b


@pytest.mark.parametrize('kind', ['xent', 'mse'])
def test_trainer_matches_numpy_adam(kind):
  rng = np.random.default_rng(0)
  x = rng.normal(size=(5, D))
  target = np.array([0, 2, 1, 1, 0]) if kind == 'xent' else rng.normal(size=(5, 3))
  w0, b0 = 0.3 * rng.normal(size=(D, 3)), 0.1 * rng.normal(size=3)
  # Batch 2 over 5 rows: batches of 2, 2 and a padded 1.
  params, history = probes.train_module(
      MLPHead(hidden_dims=(), out_dim=3), x, target, kind, learning_rate=0.05, batch_size=2,
      epochs=3, seed=7, params={'output': {'kernel': w0, 'bias': b0}})
  w, b = _numpy_adam_linear(x, target, kind, w0, b0, 0.05, 2, 3, 7)
  np.testing.assert_allclose(params['output']['kernel'], w, rtol=1e-4, atol=1e-5)
  np.testing.assert_allclose(params['output']['bias'], b, rtol=1e-4, atol=1e-5)
  assert len(history) == 3


# ---- Linear probe / classification ----

def test_remap_labels():
  train_idx, test_idx, classes = probes.remap_labels([7, 2, 2, 9], [9, 2])
  np.testing.assert_array_equal(classes, [2, 7, 9])
  np.testing.assert_array_equal(train_idx, [1, 0, 0, 2])
  np.testing.assert_array_equal(test_idx, [2, 0])
  with pytest.raises(ValueError, match=r'\[5\] are absent from train'):
    probes.remap_labels([7, 2, 2, 9], [9, 5])


def test_probe_defaults_are_the_authors():
  sig = inspect.signature(probes.fit_linear_probe).parameters
  assert (sig['learning_rate'].default, sig['batch_size'].default, sig['epochs'].default,
          sig['standardize'].default) == (3e-4, 256, 20, False)


def _class_data(rng):
  # Dataset tool ids 3, 5, 8. Train counts 100 / 200 / 100 (majority: 5);
  # test counts 50 / 30 / 20, so always answering 5 scores 30 %.
  train = np.repeat([3, 5, 8], [100, 200, 100])
  test = np.repeat([3, 5, 8], [50, 30, 20])
  means = 4.0 * rng.normal(size=(9, D))
  return _blobs(train, rng, means=means), train, _blobs(test, rng, means=means), test


def test_classify_separable():
  rng = np.random.default_rng(0)
  x_tr, y_tr, x_te, y_te = _class_data(rng)
  out = probes.classify(x_tr, y_tr, x_te, y_te, num_classes=3, learning_rate=1e-2)
  assert out['accuracy'] >= 0.97
  assert out['classes'] == [3, 5, 8] and out['num_classes'] == 3
  assert out['chance_uniform'] == pytest.approx(1 / 3)
  assert out['chance_majority'] == pytest.approx(0.3)
  assert (out['num_train'], out['num_test']) == (400, 100)
  with pytest.raises(ValueError, match='Expected 9 classes'):
    probes.classify(x_tr, y_tr, x_te, y_te, num_classes=9)
  with pytest.raises(ValueError, match='absent from train'):
    probes.classify(x_tr, y_tr, x_te, np.full(100, 4), learning_rate=1e-2)


def test_classify_shuffled_labels_is_chance():
  rng = np.random.default_rng(1)
  x_tr, y_tr, x_te, y_te = _class_data(rng)
  out = probes.classify(x_tr, rng.permutation(y_tr), x_te, y_te, learning_rate=1e-2)
  # Binomial sd of a 100-example accuracy near 1/3 is ~0.05.
  assert abs(out['accuracy'] - 1 / 3) < 0.2


def test_probe_is_deterministic_and_standardises():
  rng = np.random.default_rng(2)
  x_tr, y_tr, _, _ = _class_data(rng)
  y = probes.remap_labels(y_tr)[0]
  p1, predict = probes.fit_linear_probe(x_tr, y, 3, seed=3)
  p2, _ = probes.fit_linear_probe(x_tr, y, 3, seed=3)
  p3, _ = probes.fit_linear_probe(x_tr, y, 3, seed=4)
  np.testing.assert_array_equal(p1['head']['output']['kernel'], p2['head']['output']['kernel'])
  assert not np.array_equal(p1['head']['output']['kernel'], p3['head']['output']['kernel'])
  assert predict(p1, x_tr[:4]).shape == (4, 3)
  ps, _ = probes.fit_linear_probe(x_tr, y, 3, standardize=True)
  np.testing.assert_allclose(ps['input']['mean'], x_tr.mean(0), rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(ps['input']['std'], x_tr.std(0), rtol=1e-5)
  np.testing.assert_array_equal(p1['input']['mean'], np.zeros(D))  # Off: identity.


def test_cross_sensor_classification_aligned_and_misaligned():
  rng = np.random.default_rng(3)
  x_tr, y_tr, x_te, y_te = _class_data(rng)
  noise = lambda x: (x + 0.3 * rng.normal(size=x.shape)).astype(np.float32)
  b_tr, b_te = _feats(x_tr, y_tr), _feats(x_te, y_te)
  aligned = _two_sensors(linear_probe_eval.classification_directions, b_tr, _feats(noise(x_tr), y_tr), b_te,
                                               _feats(noise(x_te), y_te), learning_rate=1e-2)
  for d in ('B->B', 'G->G', 'B->G', 'G->B'):
    assert aligned[d]['accuracy'] >= 0.95, d
  assert aligned['within'] == pytest.approx(
      (aligned['B->B']['accuracy'] + aligned['G->G']['accuracy']) / 2)
  assert aligned['across'] == pytest.approx(
      (aligned['B->G']['accuracy'] + aligned['G->B']['accuracy']) / 2)
  assert aligned['chance_uniform'] == pytest.approx(1 / 3) and aligned['num_classes'] == 3
  # GelSlim puts each tool where Bubble puts the next one: a probe trained on
  # one sensor reads the other's tool 3 as 5, 5 as 8, 8 as 3.
  shifted = {3: 5, 5: 8, 8: 3}
  means = 4.0 * rng.normal(size=(9, D))
  g = lambda y: _blobs(np.vectorize(shifted.get)(y), rng, means=means)
  misaligned = _two_sensors(linear_probe_eval.classification_directions, 
      _feats(_blobs(y_tr, rng, means=means), y_tr), _feats(g(y_tr), y_tr),
      _feats(_blobs(y_te, rng, means=means), y_te), _feats(g(y_te), y_te), learning_rate=1e-2)
  assert misaligned['within'] >= 0.95 and misaligned['across'] <= 0.1


def test_classification_intervals_resample_test_grasps():
  """Rows of tool 8 in the GelSlim test set sit at tool 3's mean, so which rows
  each probe gets right is known; the intervals must be the bootstrap of
  those rows over the test grasps (two fingers per grasp)."""
  rng = np.random.default_rng(7)
  x_tr, y_tr, x_te, y_te = _class_data(rng)
  means = 8.0 * rng.normal(size=(9, D))
  grasps = lambda f: {**f, 'grasp_id': np.arange(len(f['h']), dtype=np.int32) // 2}
  bad = y_te == 8
  g_te = _blobs(np.where(bad, 3, y_te), rng, means=means)
  out = _two_sensors(linear_probe_eval.classification_directions, 
      _feats(_blobs(y_tr, rng, means=means), y_tr), _feats(_blobs(y_tr, rng, means=means), y_tr),
      grasps(_feats(_blobs(y_te, rng, means=means), y_te)), grasps(_feats(g_te, y_te)),
      learning_rate=1e-2, bootstrap_samples=300, seed=1)
  # Probes trained on clean features read the displaced tool-8 rows as tool 3.
  every = np.ones(100, bool)
  correct = {'B->B': every, 'G->G': ~bad, 'B->G': ~bad, 'G->B': every}
  tool, grasp_id = y_te, np.arange(100) // 2
  for d, c in correct.items():
    assert out[d]['accuracy'] == pytest.approx(np.mean(c)), d
    assert out[d]['ci95'] == bootstrap.accuracy_interval(c, tool, grasp_id, num_samples=300,
                                                         seed=1), d
  for name, (d1, d2) in (('within', ('B->B', 'G->G')), ('across', ('B->G', 'G->B'))):
    want = bootstrap.mean_accuracy_interval([(correct[d1], tool, grasp_id),
                                             (correct[d2], tool, grasp_id)],
                                            num_samples=300, seed=1)
    assert out[f'{name}_ci95'] == want
    assert want[0] < out[name] < want[1]
  assert out['G->G']['ci95'][1] < 1.0 and out['B->B']['ci95'] == [1.0, 1.0]
  with pytest.raises(KeyError, match='grasp_id'):
    no_grasp = {k: v for k, v in _feats(x_te, y_te).items() if k != 'grasp_id'}
    _two_sensors(linear_probe_eval.classification_directions, _feats(x_tr, y_tr), _feats(x_tr, y_tr), no_grasp,
                                       no_grasp, epochs=1)


# ---- Pose ----

def test_pose_error_stats_signs_and_thresholds():
  true = np.array([[0.0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]])
  err = np.array([[1.0, -2, -6], [1, -2, 4], [1, -2, 11], [1, -2, 5]])
  out = probes.pose_error_stats(true + err, true)
  # Predictions above the truth give positive errors.
  assert out['y_mm'] == pytest.approx({'mean': 1.0, 'std': 0.0})
  assert out['z_mm'] == pytest.approx({'mean': -2.0, 'std': 0.0})
  # theta errors -6, 4, 11, 5: mean 14/4 = 3.5; deviations -9.5, .5, 7.5, 1.5.
  theta_std = np.sqrt((9.5 ** 2 + 0.5 ** 2 + 7.5 ** 2 + 1.5 ** 2) / 4)
  assert out['theta_deg'] == pytest.approx({'mean': 3.5, 'std': theta_std})
  assert out['theta_within_5'] == 0.5  # 4 and 5 (inclusive).
  assert out['theta_within_10'] == 0.75
  assert out['num_test'] == 4


W_POSE = np.random.default_rng(10).normal(size=(D, 3)) * [2.0, 1.0, 8.0]  # mm, mm, deg.


def _pose_feats(n, rng, tool=None, offset=0.0):
  """Pose linear in h, with the map's sign flipped on finger 1 (so one head
  for both fingers could not fit it)."""
  h = (rng.normal(size=(n, D)) + offset).astype(np.float32)
  sign = np.where(np.arange(n) % 2 == 1, -1.0, 1.0)[:, None]
  pose = (sign * (h @ W_POSE) + [1.0, -3.0, 10.0]).astype(np.float32)
  return _feats(h, np.zeros(n) if tool is None else tool, pose)


POSE_KW = dict(epochs=30, batch_size=64)


def test_pose_head_recovers_linear_map_per_finger():
  rng = np.random.default_rng(4)
  train, test = _pose_feats(512, rng), _pose_feats(256, rng)
  out = pose_eval.pose_estimation(train, test, **POSE_KW)
  target_std = test['pose'].std(0)
  for i, axis in enumerate(probes.POSE_AXES):
    assert out[axis]['std'] < 0.1 * target_std[i], axis
    assert abs(out[axis]['mean']) < 0.05 * target_std[i], axis
  assert out['theta_within_5'] > 0.95 and set(out['per_finger']) == {'finger_0', 'finger_1'}
  assert out['per_finger']['finger_0']['num_test'] == 128


def test_pose_predictions_in_original_units():
  rng = np.random.default_rng(5)
  train = _pose_feats(512, rng)
  heads = probes.fit_pose_per_finger(train, **POSE_KW)
  params, _ = heads[0]
  rows = train['finger'] == 0
  np.testing.assert_allclose(params['target']['mean'], train['pose'][rows].mean(0), rtol=1e-5)
  pred = probes.predict_pose_per_finger(heads, train)
  assert abs(pred[:, 2].mean() - 10.0) < 1.0  # Un-standardised: theta offset 10 deg is back.
  with pytest.raises(ValueError, match='No pose head for finger 1'):
    probes.predict_pose_per_finger({0: heads[0]}, train)


def test_cross_sensor_pose_pools_errors():
  rng = np.random.default_rng(6)
  tr, te = _pose_feats(512, rng), _pose_feats(256, rng)
  g = lambda f: {**f, 'h': (f['h'] + 0.5 * rng.normal(size=f['h'].shape)).astype(np.float32)}
  out = _two_sensors(pose_eval.pose_directions, tr, g(tr), te, g(te), **POSE_KW)
  for name, (d1, d2) in (('within', ('B->B', 'G->G')), ('across', ('B->G', 'G->B'))):
    for axis in probes.POSE_AXES:
      m1, m2 = out[d1][axis]['mean'], out[d2][axis]['mean']
      s1, s2 = out[d1][axis]['std'], out[d2][axis]['std']
      pooled = (m1 + m2) / 2  # Equal group sizes.
      pooled_var = (s1 ** 2 + s2 ** 2) / 2 + ((m1 - pooled) ** 2 + (m2 - pooled) ** 2) / 2
      assert out[name][axis]['mean'] == pytest.approx(pooled, abs=1e-9)
      assert out[name][axis]['std'] == pytest.approx(np.sqrt(pooled_var), rel=1e-6)
    assert out[name]['num_test'] == 512
  assert out['B->B']['theta_deg']['std'] < out['B->G']['theta_deg']['std']


def test_cross_sensor_pose_intervals_pool_grasps_of_both_directions():
  rng = np.random.default_rng(8)
  tr, te = _pose_feats(512, rng), _pose_feats(256, rng)
  te['grasp_id'] = np.arange(256, dtype=np.int32) // 2  # Fingers alternate: pairs are grasps.
  g = lambda f: {**f, 'h': (f['h'] + 0.5 * rng.normal(size=f['h'].shape)).astype(np.float32)}
  g_tr, g_te = g(tr), g(te)
  out = _two_sensors(pose_eval.pose_directions, tr, g_tr, te, g_te, bootstrap_samples=200, seed=2, **POSE_KW)
  # The same heads, refitted (deterministic given the seed), give the errors.
  heads = {s: probes.fit_pose_per_finger(f, seed=2, **POSE_KW) for s, f in
           (('bubble', tr), ('gelslim', g_tr))}
  tests = {'bubble': te, 'gelslim': g_te}
  err = {d: probes.predict_pose_per_finger(heads[s], tests[t]) - tests[t]['pose']
         for d, (s, t) in DIRECTIONS.items()}
  boot = dict(num_samples=200, seed=2)
  labels = (te['tool'], te['grasp_id'])
  for d in DIRECTIONS:
    want = bootstrap.pose_intervals(err[d], *labels, **boot)
    np.testing.assert_allclose(out[d]['ci95']['theta_deg']['std'], want['theta_deg']['std'],
                               rtol=1e-5)
  for name, (d1, d2) in (('within', ('B->B', 'G->G')), ('across', ('B->G', 'G->B'))):
    tool, grasp_id = (np.r_[a, a] for a in labels)  # A grasp's rows in both directions.
    want = bootstrap.pose_intervals(np.concatenate([err[d1], err[d2]]), tool, grasp_id, **boot)
    for axis in probes.POSE_AXES:
      for stat in ('mean', 'std'):
        np.testing.assert_allclose(out[name]['ci95'][axis][stat], want[axis][stat], rtol=1e-4,
                                   atol=1e-6)
        lo, hi = out[name]['ci95'][axis][stat]
        assert lo <= out[name][axis][stat] <= hi, (name, axis, stat)
    assert set(out[name]['ci95']) == {*probes.POSE_AXES, 'theta_within_5', 'theta_within_10'}


# ---- Insertion proxy ----

def test_insertion_success_rule():
  pred = np.array([0, 1, 1, 2, 2])
  true = np.array([0, 1, 2, 2, 2])
  err = np.array([[1.9, -1.9, 4.9],  # right class, inside: success
                  [2.0, 0.0, 0.0],   # |y| = 2 is not < 2 mm
                  [0.0, 0.0, 0.0],   # wrong class
                  [0.0, 0.0, -5.0],  # |theta| = 5 is not < 5 deg
                  [0.0, -2.5, 0.0]])  # |z| too large
  np.testing.assert_array_equal(insertion.insertion_success(pred, true, err),
                                [True, False, False, False, False])
  np.testing.assert_array_equal(
      insertion.insertion_success(pred, true, err, theta_tol_deg=6, yz_tol_mm=3),
      [True, True, False, True, True])


def test_stratified_trials():
  even = insertion.stratified_trials(np.repeat([4, 9, 10], 20), 30, seed=0)
  assert len(set(even.tolist())) == 30
  np.testing.assert_array_equal(np.bincount(even // 20), [10, 10, 10])
  np.testing.assert_array_equal(even, insertion.stratified_trials(np.repeat([4, 9, 10], 20), 30))
  # Tool 10 has only 5 examples: its 5 remaining slots go round-robin to the others.
  short = insertion.stratified_trials(np.repeat([4, 9, 10], [20, 20, 5]), 30)
  np.testing.assert_array_equal(np.bincount(np.repeat([0, 1, 2], [20, 20, 5])[short]), [13, 12, 5])


def test_insertion_proxy_end_to_end():
  rng = np.random.default_rng(7)
  tools = np.repeat([4, 9, 10], 86)[:256]  # 86 / 86 / 84 rows.
  tools_tr = rng.permutation(np.repeat([4, 9, 10], 171)[:512])
  means = 6.0 * rng.normal(size=(11, D))
  # Features carry the tool (cluster centre) and the pose; GelSlim = Bubble + small noise.
  tr = _pose_feats(512, rng, tools_tr, means[tools_tr])
  te = _pose_feats(256, rng, tools, means[tools])
  gel = {**te, 'h': (te['h'] + 0.05 * rng.normal(size=te['h'].shape)).astype(np.float32)}
  kw = dict(probe_kw={'learning_rate': 1e-2}, pose_kw=POSE_KW)
  out = insertion.insertion_proxy(tr, gel, **kw)
  assert 'offline proxy' in out['note']
  assert out['num_trials'] == 30 and out['num_test'] == 256
  assert sorted(np.bincount(out['trial_tools'])[[4, 9, 10]].tolist()) == [10, 10, 10]
  assert out['successes'] == round(out['success_rate_trials'] * 30)
  assert out['class_correct_trials'] == 30 and out['class_accuracy_all'] == 1.0
  assert out['tolerances'] == {'theta_deg': 5.0, 'y_mm': 2.0, 'z_mm': 2.0}
  # Infinite tolerances: success = right class; zero tolerances: nothing succeeds.
  loose = insertion.insertion_proxy(tr, gel, theta_tol_deg=np.inf, yz_tol_mm=np.inf, **kw)
  assert loose['successes'] == 30 and loose['success_rate_all'] == 1.0
  tight = insertion.insertion_proxy(tr, gel, theta_tol_deg=0.0, yz_tol_mm=0.0, **kw)
  assert tight['successes'] == 0


def test_a_collapsed_probe_is_warned_and_marked_and_chance_counts_the_classes_present():
  """Features that carry nothing: every probe predicts the train majority, which the
  evaluation warns about and the table marks; a test split holding 2 of the 3 trained
  classes states chance over those 2 beside 1/C."""
  from cttp_jax.evaluation import tables  # pylint: disable=g-import-not-at-top
  y_tr = np.array([0] * 30 + [1] * 10 + [2] * 10)
  y_te = np.array([0] * 6 + [1] * 6)  # Tool 2 is not in the test split.
  flat = lambda n: np.zeros((n, D), np.float32)
  with pytest.warns(probes.CollapsedProbeWarning, match="predicts one class"):
    found = _two_sensors(linear_probe_eval.classification_directions, _feats(flat(50), y_tr), _feats(flat(50), y_tr),
                                               _feats(flat(12), y_te), _feats(flat(12), y_te))
  assert all(found[d]['predicted_classes'] == 1 for d in ('B->B', 'G->G', 'B->G', 'G->B'))
  assert found['within'] == pytest.approx(0.5)  # The majority's share, not a result.
  assert (found['test_classes'], found['chance_present']) == (2, pytest.approx(0.5))
  assert found['chance_uniform'] == pytest.approx(1 / 3)
  table = tables.classification_table({'flat': {'unseen_grasps': found, 'unseen_tools': found}})
  assert '50.0 [' in table and '(one class predicted)' in table
  assert '| Chance (1/C, classes in the test split) | 50.0 |' in table


def test_three_sensors_within_is_the_diagonal_and_across_the_rest():
  rng = np.random.default_rng(11)
  x_tr, y_tr, x_te, y_te = _class_data(rng)
  sensors = ("bubble", "gelslim", "digit")
  noise = lambda x, s: x + s * rng.normal(size=x.shape).astype(np.float32)
  train = {s: _feats(noise(x_tr, i), y_tr) for i, s in enumerate(sensors)}
  test = {s: _feats(noise(x_te, i), y_te) for i, s in enumerate(sensors)}
  out = linear_probe_eval.classification_directions(train, test, learning_rate=1e-2, bootstrap_samples=50)
  pairs = linear_probe_eval.pairwise_classification(train, test, learning_rate=1e-2, bootstrap_samples=50)
  acc = {f"{s[0].upper()}->{d[0].upper()}": pairs["pairs"][s, d]["accuracy"]
         for s in sensors for d in sensors}
  assert list(out)[:9] == ["B->B", "B->G", "B->D", "G->G", "G->B", "G->D", "D->D", "D->B", "D->G"]
  assert out["within"] == pytest.approx(np.mean([acc["B->B"], acc["G->G"], acc["D->D"]]))
  assert out["across"] == pytest.approx(np.mean([acc[d] for d in
                                                 ("B->G", "B->D", "G->B", "G->D", "D->B", "D->G")]))
  assert out["within_ci95"][0] <= out["within"] <= out["within_ci95"][1]
