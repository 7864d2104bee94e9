"""The frame measurements of data_prep/validation/sim_vs_real.py, on images whose answer is known."""

import numpy as np
from scipy import special

from data_prep.validation import frame_measures as fm
from data_prep.validation import sim_vs_real

N = 103  # Tile size as cut from the authors' figures.


def _coords():
  x = np.tile(np.arange(N, dtype=np.float32), (N, 1))
  return x, x.T.copy()


def test_make_grid_layout_and_min_max_like_torchvision():
  batch = np.arange(2 * 3 * 4 * 1, dtype=np.float32).reshape(2, 3, 4, 1) - 5.0
  grid = sim_vs_real.make_grid(batch, nrow=4, pad=2)
  # torchvision lays 2 images with nrow=4 out in one row of 2: (2 + 3 + 2, 2 + 2 * (4 + 2)).
  assert grid.shape == (7, 14, 1)
  scaled = (batch - batch.min()) / (batch.max() - batch.min())
  np.testing.assert_allclose(grid[2:5, 2:6], scaled[0])
  np.testing.assert_allclose(grid[2:5, 8:12], scaled[1])
  assert grid[:2].max() == 0 and grid[:, 6:8].max() == 0


def test_unblend_inverts_an_alpha_overlay():
  rng = np.random.default_rng(0)
  under, top = rng.uniform(size=(2, 5, 5, 3))
  np.testing.assert_allclose(fm.unblend(0.8 * top + 0.2 * under, under), top, atol=1e-12)


def test_cut_tiles_finds_the_tiles_of_a_drawn_grid():
  page = np.full((480, 640, 3), 255, np.uint8)
  grid = np.zeros((4 * 26 + 2, 4 * 26 + 2, 3), np.uint8)
  for i in range(16):
    r, c = divmod(i, 4)
    grid[2 + 26 * r:26 + 26 * r, 2 + 26 * c:26 + 26 * c] = 10 * i + 5
  page[100:206, 200:306] = grid
  tiles = fm.cut_tiles(page, tile_hw=(24, 24))
  assert len(tiles) == 16
  for i, tile in enumerate(tiles):
    np.testing.assert_allclose(tile, (10 * i + 5) / 255)


def test_edge_bar_and_pressed_fraction_of_a_synthetic_tile():
  x, y = _coords()
  sigma = 2.0
  body = 0.5 * (1 + special.erf((x - 40) / (sigma * np.sqrt(2))))  # Vertical edge at x = 40.
  d = np.abs((x - 70) * np.cos(np.radians(30)) + (y - 50) * np.sin(np.radians(30)))
  bar = (d < 2.0) * (x > 45) * 0.1  # 4 px wide, at 60 degrees from the x axis.
  m = fm.bubble_tile((0.2 + 0.6 * body + bar).astype(np.float32))
  assert abs(m["pressed"] - 62 / N) < 0.02
  # 10-90 % width of a Gaussian step, with the measure's own 1-pixel smoothing.
  expected = 2.563 * np.hypot(sigma, 1.0) * 100 / N
  assert abs(m["sharp_edge_width"] - expected) < 0.25 * expected
  assert abs(abs(m["edge_angle"]) - 90) < 1 and abs(m["edge_offset"] - (51 - 40) * 100 / N) < 2
  assert abs(m["bar_width"] - 4 * 100 / N) < 0.8 and abs(m["bar_angle"] - 60) < 2
  assert m["step"] > 0.55


def test_noise_grain_grows_with_the_noise_correlation_length():
  rng = np.random.default_rng(0)
  white = rng.standard_normal((N, N)).astype(np.float32)
  background = np.ones((N, N), bool)
  fine = fm.noise_grain(0.5 + 0.01 * white, background, 1.0, 100 / N)
  coarse = fm.noise_grain(0.5 + 0.01 * fm._blur(white, 2.0), background, 1.0, 100 / N,
                          highpass_px=30.0)  # Far above the grain, so it barely shortens it.
  # White noise decorrelates within a pixel; a Gaussian of sigma s at lag 2 s sqrt(ln 2).
  assert fine["grain"] < 100 / N
  assert abs(coarse["grain"] - 2 * 2.0 * np.sqrt(np.log(2)) * 100 / N) < 0.8
  assert abs(sum(fine["spectrum"]) - 1) < 1e-6 and fine["spectrum"][-1] > coarse["spectrum"][-1]


def _dot_tile(shift_px: float, pitch: float = 8.0) -> np.ndarray:
  x, y = _coords()
  tile = np.full((N, N, 3), 0.6, np.float32)
  for cy in np.arange(6, N - 4, pitch):
    for cx in np.arange(6, N - 4, pitch):
      r2 = (x - cx - shift_px) ** 2 + (y - cy) ** 2
      tile -= 0.3 * np.exp(-r2 / 2.0)[..., None]
  return tile


def test_marker_pitch_and_shift_of_a_dot_lattice():
  tiles = [_dot_tile(0.0) for _ in range(4)] + [_dot_tile(1.5)]
  structure, markers = fm.gelslim_structure(tiles)
  m = fm.gelslim_tile(tiles[0], structure[0], markers[0])
  assert abs(m["marker_pitch"] - 8 * 100 / N) < 0.3
  shifts = fm.marker_displacement(markers, pitch_px=8.0)
  assert shifts[0]["marker_shift"] < 0.2
  assert abs(shifts[-1]["marker_shift"] - 1.5 * 100 / N) < 0.4


def test_shared_structure_is_high_only_for_matching_views():
  x, y = _coords()
  rng = np.random.default_rng(1)
  bubbles, gels = [], []
  for _ in range(6):
    a, c = rng.uniform(0, np.pi), rng.uniform(-5, 5)
    edge = lambda xx, yy: (((xx - 51) * np.cos(a) + (yy - 51) * np.sin(a) - c) > 0).astype(np.float32)
    bubbles.append(edge(x, y))
    # What the GelSlim sees: the Bubble's central window, magnified to a whole tile.
    (r0, r1), (c0, c1) = fm.GELSLIM_IN_BUBBLE["rows"], fm.GELSLIM_IN_BUBBLE["cols"]
    gx = c0 * N + x * (c1 - c0)
    gy = r0 * N + y * (r1 - r0)
    gels.append(np.abs(np.gradient(fm._blur(edge(gx, gy), 1.0))[1]) + np.abs(
        np.gradient(fm._blur(edge(gx, gy), 1.0))[0]))
  shared = fm.shared_structure(bubbles, gels)
  assert shared["matched"] > 0.5 and shared["unmatched"] < 0.2
