"""Alignment metrics on hand-made matrices whose answers are worked out here,
plus the t-SNE figure."""

import json

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from cttp_jax.evaluation import metrics, tsne
from cttp_jax.evaluation.evaluators import alignment as alignment_eval
from cttp_jax.evaluation.evaluators import knn as knn_eval
from cttp_jax.evaluation.evaluators import retrieval as retrieval_eval


def _angles(degrees):
  r = np.deg2rad(np.asarray(degrees, np.float64))
  return np.stack([np.cos(r), np.sin(r)], axis=1)


# ---- Retrieval ----

# Unit rows. Cosine matrix S[i, j] = b_i . g_j:
#        g0=(.6,.8) g1=(1,0) g2=(0,1)
#  b0=(1,0)    .60     1.00     0.00   -> partner g0 beaten by g1: rank 2
#  b1=(.8,.6)  .96     0.80     0.60   -> partner g1 beaten by g0: rank 2
#  b2=(0,1)    .80     0.00     1.00   -> rank 1
# Columns read as G->B queries: g0 partner b0 (.6) beaten by .96 and .8: rank 3;
# g1 partner b1 (.8) beaten by 1.0: rank 2; g2: rank 1.
B3 = np.array([[1.0, 0.0], [0.8, 0.6], [0.0, 1.0]])
G3 = np.array([[0.6, 0.8], [1.0, 0.0], [0.0, 1.0]])


def test_retrieval_ranks_hand_made():
  scale = np.array([[3.0], [0.5], [7.0]])  # Cosine: row norms must not matter.
  np.testing.assert_array_equal(retrieval_eval.retrieval_ranks(B3 * scale, G3), [2, 2, 1])
  np.testing.assert_array_equal(retrieval_eval.retrieval_ranks(G3, B3 * scale), [3, 2, 1])
  out = retrieval_eval.cross_sensor_retrieval(B3, G3, gallery_size=256)
  assert out['gallery_size'] == 3 and out['num_galleries'] == 1
  assert out['B->G'] == pytest.approx({'R@1': 1 / 3, 'R@5': 1.0, 'R@10': 1.0,
                                       'median_rank': 2.0, 'mean_rank': 5 / 3})
  assert out['G->B'] == pytest.approx({'R@1': 1 / 3, 'R@5': 1.0, 'R@10': 1.0,
                                       'median_rank': 2.0, 'mean_rank': 2.0})


def test_retrieval_ties_are_pessimistic():
  same = np.ones((5, 4))  # A collapsed representation must not score R@1 = 1.
  np.testing.assert_array_equal(retrieval_eval.retrieval_ranks(same, same), [5] * 5)


def test_retrieval_fixed_gallery():
  rng = np.random.default_rng(0)
  b = rng.normal(size=(50, 8))
  g = b + 0.01 * rng.normal(size=b.shape)
  out = retrieval_eval.cross_sensor_retrieval(b, g, gallery_size=20, seed=3)
  assert out['gallery_size'] == 20 and out['B->G']['R@1'] == 1.0 and out['G->B']['median_rank'] == 1
  assert retrieval_eval.cross_sensor_retrieval(b, g, gallery_size=20, seed=3) == out  # Deterministic.
  # A random gallery of 20 pairs: rank of the partner is ~uniform on 1..20.
  noise = retrieval_eval.cross_sensor_retrieval(b, rng.normal(size=b.shape), gallery_size=20,
                                         num_galleries=4)
  assert noise['num_galleries'] == 4 and set(noise['B->G']['std']) == set(noise['B->G']) - {'std'}
  assert 5 < noise['B->G']['mean_rank'] < 16
  small = retrieval_eval.cross_sensor_retrieval(b[:10], g[:10], gallery_size=20, num_galleries=4)
  assert small['gallery_size'] == 10 and small['num_galleries'] == 1  # All rows; one gallery.
  np.testing.assert_array_equal(metrics.subsample_indices(50, 20, 3),
                                np.sort(np.random.default_rng(3).choice(50, 20, replace=False)))


# ---- Alignment, uniformity, modality gap ----

def test_alignment_hand_made():
  x = np.array([[1.0, 0.0], [0.0, 2.0]])
  assert alignment_eval.alignment(x, 5 * x) == 0.0
  # Pair 0: (1,0) vs (0,1), squared distance 2. Pair 1: (0,1) vs (0,1), 0.
  y = np.array([[0.0, 1.0], [0.0, 3.0]])
  assert alignment_eval.alignment(x, y) == pytest.approx(1.0)
  assert alignment_eval.alignment(x, y, alpha=1.0) == pytest.approx(np.sqrt(2) / 2)


def test_uniformity_hand_made_and_blocked():
  # 0, 90, 180 degrees: squared distances 2, 4, 2.
  expected = np.log((2 * np.exp(-2 * 2) + np.exp(-2 * 4)) / 3)
  assert alignment_eval.uniformity(_angles([0, 90, 180]) * [[1], [2], [3]]) == pytest.approx(expected)
  # More rows than one block (1024): compare with scipy's pdist.
  x = np.random.default_rng(1).normal(size=(1100, 6))
  u = x / np.linalg.norm(x, axis=1, keepdims=True)
  ref = np.log(np.mean(np.exp(-2 * pdist(u, 'sqeuclidean'))))
  assert alignment_eval.uniformity(x) == pytest.approx(ref, rel=1e-10)


def test_modality_gap_hand_made():
  b = np.array([[2.0, 0.0], [0.0, 1.0]])  # Centroid of normalised rows (.5, .5).
  g = np.array([[-1.0, 0.0], [0.0, -4.0]])  # (-.5, -.5).
  assert alignment_eval.modality_gap(b, g) == pytest.approx(np.sqrt(2))
  assert alignment_eval.modality_gap(b, 3 * b) == pytest.approx(0.0)
  # A set and its copy rotated by 90 degrees: centroids (cos 10, sin 10)-ish, gap
  # = |c| * |1 - e^{i 90}| = |c| sqrt 2, with c the mean of the unit vectors.
  a = _angles([0, 20])
  c = np.linalg.norm(a.mean(0))
  assert alignment_eval.modality_gap(a, _angles([90, 110])) == pytest.approx(c * np.sqrt(2))


# ---- Sensor mixing ----

def test_mixing_alternating_circle_and_separated_clusters():
  ring = _angles(np.arange(8) * 45.0)
  b, g = ring[0::2], ring[1::2]  # Alternating: both neighbours are the other sensor.
  out = alignment_eval.sensor_mixing(b, g, k=2)
  assert out['mixing'] == 1.0 and out['ideal'] == pytest.approx(4 / 7)
  assert out['normalised'] == pytest.approx(7 / 4) and out['k'] == 2
  # Two tight clusters, one per sensor: no neighbour comes from the other.
  rng = np.random.default_rng(0)
  b = _angles(rng.uniform(-5, 5, 5))
  g = _angles(rng.uniform(85, 95, 5))
  assert alignment_eval.sensor_mixing(b, g, k=4)['mixing'] == 0.0
  # k = everyone else: observed equals the ideal n_other / (n - 1) = 5/9.
  full = alignment_eval.sensor_mixing(b, g, k=9)
  assert full['mixing'] == pytest.approx(5 / 9) and full['normalised'] == pytest.approx(1.0)


def test_mixing_ideal_unequal_sizes():
  rng = np.random.default_rng(0)
  # 2 + 4 points. Ideal: 2 points with 4/5 others, 4 points with 2/5: 16/30.
  out = alignment_eval.sensor_mixing(rng.normal(size=(2, 3)), rng.normal(size=(4, 3)), k=5)
  assert out['ideal'] == pytest.approx(8 / 15) and out['mixing'] == pytest.approx(8 / 15)


# ---- kNN tool purity ----

# Angles 0, 10, 25 | 90, 100, 115 with labels A A B | B B A (A=0, B=1).
TOY = _angles([0, 10, 25, 90, 100, 115])
TOY_LABELS = np.array([0, 0, 1, 1, 1, 0])


@pytest.mark.parametrize('k, correct', [
    # k=1: 0->10(A) ok, 10->0(A) ok, 25->10(A) wrong, 90->100(B) ok, 100->90(B) ok,
    #      115->100(B) wrong.
    (1, 4),
    # k=2: 1-1 ties go to the nearest: 0:{10A,25B}->A ok, 10:{0A,25B}->A ok,
    #      25:{10A,0A} wrong, 90:{100B,115A}->B ok, 100:{90B,115A}->B ok, 115:{100B,90B} wrong.
    (2, 4),
    # k=3 adds the third nearest: 0:+90B -> B wrong, 10:+90B -> B wrong, 25:+90B -> A wrong,
    #      90:+25B ok, 100:+25B ok, 115:+25B -> B wrong.
    (3, 2),
])
def test_knn_accuracy_leave_one_out(k, correct):
  assert knn_eval.knn_accuracy(TOY, TOY_LABELS, k=k) == pytest.approx(correct / 6)


def test_tool_purity_paired_copies():
  out = alignment_eval.tool_purity(TOY, 2 * TOY, TOY_LABELS, k=1)
  # Pooled / across: every point's nearest neighbour is its twin from the other sensor.
  assert out['pooled'] == 1.0 and out['across'] == 1.0 and out['B->G'] == 1.0
  assert out['bubble'] == pytest.approx(4 / 6) and out['gelslim'] == pytest.approx(4 / 6)
  assert out['majority'] == 0.5


def test_knn_excludes_self_and_checks_k():
  nn = metrics.knn_indices(TOY, TOY, 2, exclude_self=True)
  np.testing.assert_array_equal(nn, [[1, 2], [0, 2], [1, 0], [4, 5], [3, 5], [4, 3]])
  with pytest.raises(ValueError, match='k=6'):
    metrics.knn_indices(TOY, TOY, 6, exclude_self=True)


# ---- Same-grasp exclusion, against brute force ----

def _brute_neighbours(points, i, k, sensor_groups):
  """Row i's k nearest (cosine, ties to the lower index), skipping i and every
  row of its group: an explicit loop over candidates."""
  u = points / np.linalg.norm(points, axis=1, keepdims=True)
  cands = [(-float(u[i] @ u[j]), j) for j in range(len(u))
           if j != i and sensor_groups[j] != sensor_groups[i]]
  return [j for _, j in sorted(cands)[:k]], len(cands)


def _grasp_rows(rng, num_grasps=15, tools=3):
  """Paired rows, two fingers per grasp, shuffled; grasp keys and tools."""
  grasp = np.repeat(np.arange(num_grasps), 2)
  order = rng.permutation(len(grasp))
  grasp = grasp[order]
  return grasp, grasp % tools


def test_sensor_mixing_excludes_own_grasp_brute_force():
  rng = np.random.default_rng(0)
  grasp, tool = _grasp_rows(rng)
  # Each grasp's rows in both sensors sit together: its partner is its nearest.
  centre = rng.normal(size=(15, 6))[grasp]
  x, y = (centre + 0.05 * rng.normal(size=centre.shape) for _ in range(2))
  pooled, sensor = np.concatenate([x, y]), np.r_[np.zeros(30), np.ones(30)]
  groups = np.r_[grasp, grasp]
  k = 5
  shares, ideals = [], []
  for i in range(60):
    nn, n_cands = _brute_neighbours(pooled, i, k, groups)
    shares.append(np.mean(sensor[nn] != sensor[i]))
    other = [j for j in range(60) if groups[j] != groups[i] and sensor[j] != sensor[i]]
    ideals.append(len(other) / n_cands)
  got = alignment_eval.sensor_mixing(x, y, k=k, grasp_x=grasp, grasp_y=grasp)
  assert got['mixing'] == pytest.approx(np.mean(shares), abs=1e-12)
  assert got['ideal'] == pytest.approx(np.mean(ideals), abs=1e-12)
  assert got['ideal'] == pytest.approx(28 / 56)  # 28 other-sensor rows of 56 candidates.
  # Without grasp keys a point's 3 nearest are its grasp's other rows (its
  # other finger, and both fingers in the other sensor): mixing 2/3 exactly.
  assert alignment_eval.sensor_mixing(x, y, k=3)['mixing'] == pytest.approx(2 / 3)
  assert alignment_eval.sensor_mixing(x, y, k=3, grasp_x=grasp, grasp_y=grasp)['mixing'] < 0.6
  with pytest.raises(ValueError, match='both sensors'):
    alignment_eval.sensor_mixing(x, y, k=k, grasp_x=grasp)


def test_tool_purity_excludes_own_grasp_brute_force():
  rng = np.random.default_rng(1)
  grasp, tool = _grasp_rows(rng)
  # Grasps of a tool are loosely clustered; rows of one grasp nearly coincide.
  centre = 1.5 * rng.normal(size=(3, 6))[tool] + rng.normal(size=(15, 6))[grasp]
  x, y = (centre + 0.05 * rng.normal(size=centre.shape) for _ in range(2))
  k = 3

  def vote(labels):  # Majority; ties to the nearest tied label.
    counts = {c: list(labels).count(c) for c in labels}
    return next(c for c in labels if counts[c] == max(counts.values()))

  def loo(points, labels, groups):
    return np.mean([vote(labels[_brute_neighbours(points, i, k, groups)[0]]) == labels[i]
                    for i in range(len(points))])

  def across(q, r):  # Queries of q, candidates the rows of r outside the query's grasp.
    uq, ur = (a / np.linalg.norm(a, axis=1, keepdims=True) for a in (q, r))
    hits = []
    for i in range(len(q)):
      cands = sorted((-float(uq[i] @ ur[j]), j) for j in range(len(r)) if grasp[j] != grasp[i])
      hits.append(vote(tool[[j for _, j in cands[:k]]]) == tool[i])
    return np.mean(hits)

  got = alignment_eval.tool_purity(x, y, tool, k=k, grasp=grasp)
  assert got['bubble'] == pytest.approx(loo(x, tool, grasp))
  assert got['gelslim'] == pytest.approx(loo(y, tool, grasp))
  assert got['pooled'] == pytest.approx(loo(np.concatenate([x, y]), np.r_[tool, tool],
                                            np.r_[grasp, grasp]))
  assert got['B->G'] == pytest.approx(across(x, y))
  assert got['G->B'] == pytest.approx(across(y, x))
  # Without exclusion the partner alone decides k=1 across: always right.
  assert alignment_eval.tool_purity(x, y, tool, k=1)['across'] == 1.0
  assert alignment_eval.tool_purity(x, y, tool, k=1, grasp=grasp)['across'] < 1.0


def test_knn_group_exclusion_checks_k():
  groups = np.array([0, 0, 1, 1, 2, 2])
  nn = metrics.knn_indices(TOY, TOY, 2, exclude_self=True, query_groups=groups,
                           reference_groups=groups)
  # Angles 0, 10, 25 | 90, 100, 115; pairs (0,10), (25,90), (100,115) are groups.
  np.testing.assert_array_equal(nn, [[2, 3], [2, 3], [1, 0], [4, 5], [3, 2], [3, 2]])
  with pytest.raises(ValueError, match='k=5'):
    metrics.knn_indices(TOY, TOY, 5, exclude_self=True, query_groups=groups,
                        reference_groups=groups)


# ---- The combined report ----

def _feats(h, tool):
  n = len(h)
  return {'h': h, 'tool': tool, 'finger': np.arange(n) % 2, 'grasp_id': np.arange(n),
          'pose': np.zeros((n, 3), np.float32)}


def test_alignment_report_identical_sensors():
  rng = np.random.default_rng(0)
  tool = rng.integers(0, 3, 40)
  h = rng.normal(size=(3, 16))[tool] + 0.3 * rng.normal(size=(40, 16))
  rep = alignment_eval.alignment_report(_feats(h, tool), _feats(2 * h, tool), gallery_size=32)
  json.dumps(rep)  # JSON-safe.
  assert rep['num_pairs'] == 40 and rep['retrieval']['gallery_size'] == 32
  assert rep['alignment'] == pytest.approx(0.0, abs=1e-12)
  assert rep['modality_gap'] == pytest.approx(0.0, abs=1e-12)
  assert rep['retrieval']['B->G']['R@1'] == 1.0
  assert set(rep['uniformity']) == {'pooled', 'bubble', 'gelslim'}
  # Twins (same grasp) are no neighbours; every other grasp sits at one place in
  # both sensors, so the 10 neighbours are 5 tied (B, G) pairs: exactly half,
  # the chance level 39 / 78.
  assert rep['sensor_mixing']['same_grasp_excluded'] and rep['tool_purity']['same_grasp_excluded']
  assert rep['sensor_mixing']['mixing'] == pytest.approx(0.5)
  assert rep['sensor_mixing']['normalised'] == pytest.approx(1.0)
  assert rep['tool_purity']['pooled'] > 0.9


def test_alignment_report_rejects_unpaired():
  rng = np.random.default_rng(0)
  h = rng.normal(size=(10, 4))
  with pytest.raises(ValueError, match='not paired'):
    alignment_eval.alignment_report(_feats(h, np.zeros(10, int)), _feats(h[:9], np.zeros(9, int)))
  with pytest.raises(ValueError, match="'tool'"):
    alignment_eval.alignment_report(_feats(h, np.zeros(10, int)), _feats(h, np.ones(10, int)))
  with pytest.raises(KeyError, match="'z'"):
    alignment_eval.alignment_report(_feats(h, np.zeros(10, int)), _feats(h, np.zeros(10, int)), key='z')


# ---- t-SNE figure ----

def _png_ok(path, min_width):
  import matplotlib.image as mpimg
  with open(path, 'rb') as f:
    assert f.read(8) == b'\x89PNG\r\n\x1a\n'
  image = mpimg.imread(path)
  assert image.shape[1] >= min_width and image.shape[0] >= 200
  assert image.std() > 0.01  # Not blank.


def test_tsne_png(tmp_path):
  rng = np.random.default_rng(0)
  tool = np.repeat([0, 4, 7], 10)
  h = 4 * rng.normal(size=(8, 6))[tool] + rng.normal(size=(30, 6))
  b, g = _feats(h, tool), _feats(h + rng.normal(size=h.shape), tool)
  names = [f'pattern_{i:02d}' for i in range(12)]
  path = tsne.plot_tsne_sensors({'bubble': b, 'gelslim': g}, str(tmp_path / 'tsne.png'),
                                tool_names=names, max_iter=250)
  _png_ok(path, min_width=600)
  grid = tsne.tsne_grid([('bs 16', b, g), ('bs 128', g, b)], str(tmp_path / 'grid.png'),
                        tool_names=names, max_iter=250, max_points=20)
  _png_ok(grid, min_width=500)
  emb = tsne.embed_sensors({'bubble': b, 'gelslim': g}, max_iter=250, max_points=20)
  assert emb['xy'].shape == (40, 2) and emb['sensor'].tolist() == [0] * 20 + [1] * 20
  np.testing.assert_array_equal(emb['tool'][:20], emb['tool'][20:])  # Same rows per sensor.
