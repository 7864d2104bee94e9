"""Measurements of sensor frames as the CTTP authors' sample figures show them.

The figures (MMintLab/CTTP, tests/dataset_check/*.png) are matplotlib renderings
of `torchvision.utils.make_grid(batch, nrow=4, padding=2, normalize=True)`:
224 x 224 tiles min-max scaled over the whole grid, so every intensity here is
in "grid units" (0 = the grid's minimum, 1 = its maximum) and every length is
in percent of the tile's width. The same functions measure our simulated frames
once they are drawn the same way (`sim_vs_real.py`), so the two are comparable
however the figure's resampling blurs them. (Over 400 lines: each measure of
docs/simulator.md with its reason, kept in one place so real and simulated frames
go through the very same code.)

Each function's docstring states its method; `docs/simulator.md` repeats them
beside the figures.
"""

from __future__ import annotations

import cv2
import numpy as np

# The GelSlim's part of the Bubble tile, from the authors' `spatially_aligned_images`
# (right finger): a 135 x 180 paste centred at (v, u) = (67, 78) * 30/7 - (0, 20)
# in the 600 x 750 resized Bubble frame, as fractions of the height and width.
GELSLIM_IN_BUBBLE = {"rows": (0.367, 0.592), "cols": (0.299, 0.539)}


def _odd(x: float) -> int:
  return max(3, int(round(x)) | 1)


def _blur(x: np.ndarray, sigma: float) -> np.ndarray:
  return cv2.GaussianBlur(x, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT)


def _disc(size: int) -> np.ndarray:
  return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


# ---------------------------------------------------------------- cutting tiles


def grid_box(figure: np.ndarray) -> tuple[int, int, int, int]:
  """(top, bottom, left, right) of the drawn grid: the rows and columns of the
  figure where most pixels are not the white page."""
  ink = figure[..., :3].astype(np.float32).mean(-1) < 250
  rows, cols = ink.sum(1), ink.sum(0)
  r = np.flatnonzero(rows > 0.5 * rows.max())
  c = np.flatnonzero(cols > 0.5 * cols.max())
  return int(r[0]), int(r[-1]) + 1, int(c[0]), int(c[-1]) + 1


def cut_tiles(figure: np.ndarray, nrow: int = 4, ncol: int = 4, tile_hw=(224, 224),
              pad: int = 2) -> list[np.ndarray]:
  """The grid's tiles, row-major, as float32 in [0, 1] (RGB; one size for all).

  The figure shows a (nrow * (h + pad) + pad)-pixel grid scaled into its box;
  each tile is cut one figure pixel inside its scaled outline, so that no
  padding blurred by the resampling is included.
  """
  top, bottom, left, right = grid_box(figure)
  sy = (bottom - top) / (nrow * (tile_hw[0] + pad) + pad)
  sx = (right - left) / (ncol * (tile_hw[1] + pad) + pad)
  h, w = int(tile_hw[0] * sy) - 2, int(tile_hw[1] * sx) - 2
  rgb = figure[..., :3].astype(np.float32) / 255.0
  tiles = []
  for r in range(nrow):
    for c in range(ncol):
      y0 = int(round(top + (pad + r * (tile_hw[0] + pad)) * sy)) + 1
      x0 = int(round(left + (pad + c * (tile_hw[1] + pad)) * sx)) + 1
      tiles.append(rgb[y0:y0 + h, x0:x0 + w])
  return tiles


def unblend(overlay: np.ndarray, under: np.ndarray, alpha: float = 0.8) -> np.ndarray:
  """Undoes `imshow(top, alpha)` drawn over `under`: top = (overlay - (1-a) under) / a."""
  return np.clip((overlay - (1 - alpha) * under) / alpha, 0.0, 1.0)


# ------------------------------------------------------------------ the Bubble


def _line_fit(points: np.ndarray):
  """Principal axis of 2D points (x, y): angle (deg from the image's x axis,
  y up, in [-90, 90)), centre, RMS residual across it, and extent along it."""
  centre = points.mean(0)
  evals, evecs = np.linalg.eigh(np.cov((points - centre).T))
  axis = evecs[:, 1]
  angle = np.degrees(np.arctan2(-axis[1], axis[0]))
  angle = (angle + 90.0) % 180.0 - 90.0
  along = (points - centre) @ axis
  return angle, centre, float(np.sqrt(max(evals[0], 0.0))), float(np.ptp(along)), axis


def _width_2a_over_p(mask: np.ndarray) -> float:
  """Mean width of thin shapes: 2 * area / perimeter (a w x L strip gives ~w)."""
  contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                 cv2.CHAIN_APPROX_NONE)
  perimeter = sum(cv2.arcLength(c, True) for c in contours)
  return 2.0 * float(mask.sum()) / max(perimeter, 1e-6)


def _largest_component(mask: np.ndarray, weight: np.ndarray) -> np.ndarray:
  count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
  if count <= 1:
    return np.zeros_like(mask, bool)
  sums = np.bincount(labels.ravel(), weights=weight.ravel(), minlength=count)
  sums[0] = -np.inf
  return labels == int(np.argmax(sums))


def bubble_body_and_bar(tile: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Splits a grey tile into the pressed body and thin bright bars.

  Method: a grey opening with a disc 9 % of the tile wide (after a 1-pixel
  Gaussian) keeps everything wider than the disc (the body); the rest, the
  white top-hat, holds the bars narrower than it.
  """
  smooth = _blur(tile, 1.0)
  body = cv2.morphologyEx(smooth, cv2.MORPH_OPEN, _disc(_odd(0.09 * tile.shape[1])))
  return body, smooth - body


def bubble_tile(tile: np.ndarray) -> dict[str, float]:
  """Measures one Bubble tile (grey, grid units). Lengths in % of the tile width.

  - pressed: fraction above half-way between the tile's 1st and 99th
    percentile; border_pressed: the same in the outer 3-pixel band.
  - step: body contrast, 95th minus 5th percentile of the body.
  - Edge: on the body's half-level contour (away from the tile border), the
    gradient g. A Gaussian step of height `step` and 10-90 % width w has peak
    gradient step / (0.98 w), so sharp_edge_width = 0.98 step / p90(g) and
    soft_side_width = 0.98 step / p25(g). The sharp part (g > 0.6 p90(g)) is
    fitted by a line: edge_angle (deg, 90 = vertical), edge_offset (distance
    from the tile centre, positive when the centre is on the pressed side),
    edge_length, edge_rms (straightness).
  - Bar: of the components of the (1-pixel smoothed) top-hat above half its
    99.8th percentile, the brightest that is at least 3 times longer than
    wide: bar_width = 2 area / perimeter, bar_length (its extent), bar_angle,
    and bar_contrast = mean top-hat on it / step.
  """
  gray = tile.mean(-1) if tile.ndim == 3 else tile
  n = gray.shape[1]
  pct = 100.0 / n
  p1, p99 = np.percentile(gray, [1, 99])
  pressed = gray > 0.5 * (p1 + p99)
  border = np.ones_like(pressed)
  border[3:-3, 3:-3] = False
  out = {"pressed": float(pressed.mean()), "border_pressed": float(pressed[border].mean())}
  body, bar = bubble_body_and_bar(gray)
  b5, b95 = np.percentile(body, [5, 95])
  step = float(b95 - b5)
  out["step"] = step
  out.update(_edge_measures(body, 0.5 * (b5 + b95), step, pct))
  out.update(_bar_measures(bar, step, pct))
  out.update(noise_grain(gray, body < 0.5 * (b5 + b95), step, pct))
  return out


def _edge_measures(body, level, step, pct) -> dict[str, float]:
  gy, gx = np.gradient(body)
  grad = np.hypot(gx, gy)
  contours, _ = cv2.findContours((body > level).astype(np.uint8), cv2.RETR_LIST,
                                 cv2.CHAIN_APPROX_NONE)
  h, w = body.shape
  pts = np.concatenate([c[:, 0, :] for c in contours]) if contours else np.zeros((0, 2), int)
  keep = (pts[:, 0] > 2) & (pts[:, 0] < w - 3) & (pts[:, 1] > 2) & (pts[:, 1] < h - 3)
  pts = pts[keep]
  nan = float("nan")
  if len(pts) < 10:
    return dict.fromkeys(("sharp_edge_width", "soft_side_width", "edge_angle", "edge_offset",
                          "edge_length", "edge_rms"), nan)
  g = grad[pts[:, 1], pts[:, 0]]
  g90, g25 = np.percentile(g, [90, 25])
  out = {"sharp_edge_width": 0.98 * step / max(g90, 1e-6) * pct,
         "soft_side_width": 0.98 * step / max(g25, 1e-6) * pct}
  strong = g > 0.6 * g90
  sharp = pts[strong].astype(np.float64)
  angle, centre, rms, length, axis = _line_fit(sharp)
  normal = np.array([-axis[1], axis[0]])
  # Orient the normal towards the body, so that the offset is positive when the
  # tile's centre lies on the pressed side of the edge.
  uphill = np.array([gx[pts[strong, 1], pts[strong, 0]].sum(), gy[pts[strong, 1], pts[strong, 0]].sum()])
  normal *= np.sign(normal @ uphill) or 1.0
  offset = float((np.array([(w - 1) / 2, (h - 1) / 2]) - centre) @ normal)
  out.update(edge_angle=float(angle), edge_offset=offset * pct, edge_length=length * pct,
             edge_rms=rms * pct)
  return out


def _bar_measures(bar, step, pct) -> dict[str, float]:
  smooth = _blur(bar, 1.0)  # Grain would otherwise form short bright specks.
  mask = smooth > 0.5 * np.percentile(smooth, 99.8)
  count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
  best, best_sum = None, 0.0
  for k in range(1, count):
    comp = labels == k
    if comp.sum() < 0.002 * bar.size:
      continue
    ys, xs = np.nonzero(comp)
    angle, _, _, length, _ = _line_fit(np.stack([xs, ys], 1).astype(np.float64))
    width = _width_2a_over_p(comp)
    total = float(smooth[comp].sum())
    if length >= 3 * width and total > best_sum:  # A bar is long and thin.
      best, best_sum = (comp, angle, length, width), total
  if best is None:
    return dict.fromkeys(("bar_width", "bar_length", "bar_angle", "bar_contrast"), float("nan"))
  comp, angle, length, width = best
  return {"bar_width": width * pct, "bar_length": length * pct, "bar_angle": float(angle),
          "bar_contrast": float(bar[comp].mean() / max(step, 1e-6))}


def noise_grain(gray: np.ndarray, background: np.ndarray, step: float, pct: float,
                highpass_px: float = 3.0) -> dict[str, float]:
  """Grain of the unpressed background.

  Method: residual r = tile - Gaussian(tile, 3 px) on the background (below
  the body's half level, eroded by 6 px). noise = std(r) / step. Its
  autocorrelation, corrected for the mask (FFT of r times mask over FFT of the
  mask) and radially averaged, gives grain = the lag where it falls to 0.5.
  spectrum: the radially averaged power spectrum of r in 8 bands (cycles per
  tile), each as a share of the total.
  """
  # Keep clear of the body's edge by the high-pass width, where it would leak in.
  mask = cv2.erode(background.astype(np.uint8), _disc(_odd(4 * highpass_px + 1))).astype(np.float32)
  nan = float("nan")
  if mask.sum() < 0.05 * mask.size:
    return {"noise": nan, "grain": nan, "spectrum": [nan] * 8}
  resid = (gray - _blur(gray, highpass_px)) * mask
  resid -= mask * resid.sum() / mask.sum()
  out = {"noise": float(np.sqrt((resid**2).sum() / mask.sum()) / max(step, 1e-6))}
  shape = [2 * s for s in gray.shape]
  power = np.abs(np.fft.fft2(resid, shape))**2
  ac = np.real(np.fft.ifft2(power)) / np.maximum(np.real(np.fft.ifft2(np.abs(np.fft.fft2(mask, shape))**2)), 1.0)
  ac = np.fft.fftshift(ac / ac[0, 0])
  cy, cx = np.array(ac.shape) // 2
  yy, xx = np.indices(ac.shape)
  radius = np.hypot(yy - cy, xx - cx).astype(int)
  radial = np.bincount(radius.ravel(), ac.ravel()) / np.bincount(radius.ravel())
  below = np.flatnonzero(radial < 0.5)
  lag = float(below[0]) if len(below) else nan
  if len(below) and below[0] > 0:  # Linear interpolation between the two lags.
    k = below[0]
    lag = k - 1 + (radial[k - 1] - 0.5) / (radial[k - 1] - radial[k])
  out["grain"] = lag * pct
  out["spectrum"] = radial_spectrum(resid)
  return out


def radial_spectrum(x: np.ndarray, bands: int = 8) -> list[float]:
  """Power of x in `bands` log-spaced rings from 1 cycle per tile to Nyquist,
  as shares of the total."""
  f = np.fft.fftshift(np.abs(np.fft.fft2(x))**2)
  cy, cx = np.array(f.shape) // 2
  yy, xx = np.indices(f.shape)
  # Frequency in cycles per tile width.
  freq = np.hypot((yy - cy) * x.shape[1] / x.shape[0], xx - cx)
  edges = np.geomspace(1.0, x.shape[1] / 2, bands + 1)
  powers = [f[(freq >= lo) & (freq < hi)].sum() for lo, hi in zip(edges[:-1], edges[1:])]
  total = max(sum(powers), 1e-12)
  return [float(p / total) for p in powers]


# ----------------------------------------------------------------- the GelSlim


def gelslim_structure(tiles: list[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
  """Per tile: the contact's colour change without markers, and the markers.

  Method: a per-channel grey closing with a disc 6 % of the tile wide removes
  the dark marker dots (their depth, summed over channels, is the marker map);
  the per-pixel median of the closed tiles over the grid is the part common to
  all grasps (LED and reference drift); structure = |closed - common| (RGB
  Euclidean norm, after a 1-pixel Gaussian).
  """
  disc = _disc(_odd(0.06 * tiles[0].shape[1]))
  closed = [cv2.morphologyEx(t, cv2.MORPH_CLOSE, disc) for t in tiles]
  markers = [(c - t).sum(-1) for c, t in zip(closed, tiles)]
  common = np.median(np.stack(closed), axis=0)
  structure = [np.linalg.norm(_blur(c - common, 1.0), axis=-1) for c in closed]
  return structure, markers


def gelslim_tile(tile: np.ndarray, structure: np.ndarray, markers: np.ndarray) -> dict[str, float]:
  """Measures one GelSlim diff tile (RGB, grid units).

  - band_contrast: 99th percentile of the structure; band_area: the share of
    the tile above half its 99.5th percentile; band_width = 2 area /
    perimeter of that mask.
  - saturated: share of pixels with a channel at the grid's 0 or 1 (< 0.02 or
    > 0.98).
  - markers: dots are local maxima of the (0.7-px smoothed) marker map above
    0.4 of its 99.5th percentile; marker_depth = the map at the dots (grid
    units, summed over channels); marker_pitch = median nearest-neighbour
    distance.
  """
  n = tile.shape[1]
  pct = 100.0 / n
  peak = np.percentile(structure, 99.5)
  band = structure > 0.5 * peak
  out = {"band_contrast": float(np.percentile(structure, 99)), "band_area": float(band.mean()),
         "band_width": _width_2a_over_p(band) * pct,
         "saturated": float(((tile < 0.02) | (tile > 0.98)).any(-1).mean())}
  dots, depth = marker_dots(markers)
  out["marker_depth"] = float(np.median(depth)) if len(dots) else float("nan")
  out["marker_pitch"] = _nn_distance(dots) * pct if len(dots) > 3 else float("nan")
  out["num_markers"] = float(len(dots))
  return out


def marker_dots(markers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Sub-pixel (x, y) centroids of marker dots and their depths."""
  m = _blur(markers, 0.7)
  peaks = (m == cv2.dilate(m, np.ones((5, 5), np.uint8))) & (m > 0.4 * np.percentile(m, 99.5))
  ys, xs = np.nonzero(peaks)
  h, w = m.shape
  keep = (ys > 0) & (ys < h - 1) & (xs > 0) & (xs < w - 1)
  ys, xs = ys[keep], xs[keep]
  cents = []
  for y, x in zip(ys, xs):
    patch = np.clip(m[y - 1:y + 2, x - 1:x + 2], 0, None)
    wsum = max(patch.sum(), 1e-9)
    oy, ox = np.mgrid[-1:2, -1:2]
    cents.append((x + (patch * ox).sum() / wsum, y + (patch * oy).sum() / wsum))
  return np.array(cents, np.float64).reshape(-1, 2), m[ys, xs]


def _nn_distance(points: np.ndarray) -> float:
  d = np.hypot(*(points[:, None, :] - points[None, :, :]).transpose(2, 0, 1))
  np.fill_diagonal(d, np.inf)
  return float(np.median(d.min(1)))


def marker_displacement(markers: list[np.ndarray], pitch_px: float) -> list[dict[str, float]]:
  """How far each tile's markers sit from their place in the other tiles.

  Method: the camera and the printed dots are fixed, so a dot's rest position
  (with the lens distortion) is the median of the nearest dots, within half a
  pitch, in the other tiles of the grid; dots matched in fewer than half of
  them are dropped. Per tile: the median and 90th percentile of the distances,
  in % of the tile width.
  """
  dots = [marker_dots(m)[0] for m in markers]
  n = markers[0].shape[1]
  out = []
  for i, own in enumerate(dots):
    dists = []
    for p in own:
      matches = []
      for j, other in enumerate(dots):
        if j == i or not len(other):
          continue
        d = np.hypot(*(other - p).T)
        k = int(np.argmin(d))
        if d[k] < 0.5 * pitch_px:
          matches.append(other[k])
      if len(matches) >= (len(dots) - 1) / 2:
        dists.append(float(np.hypot(*(p - np.median(matches, axis=0)))))
    out.append({"marker_shift": float(np.median(dists)) * 100 / n if dists else float("nan"),
                "marker_shift_p90": float(np.percentile(dists, 90)) * 100 / n if dists
                                    else float("nan")})
  return out


# ------------------------------------------------------------- what both share


def bubble_view_of_gelslim(bubble_tile_gray: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
  """The part of a Bubble tile that the GelSlim sees, resized to its tile's (rows, cols)."""
  h, w = bubble_tile_gray.shape
  (r0, r1), (c0, c1) = GELSLIM_IN_BUBBLE["rows"], GELSLIM_IN_BUBBLE["cols"]
  crop = bubble_tile_gray[int(r0 * h):int(np.ceil(r1 * h)), int(c0 * w):int(np.ceil(c1 * w))]
  return cv2.resize(crop, shape[::-1], interpolation=cv2.INTER_LINEAR)


def _edges(x: np.ndarray, sigma: float) -> np.ndarray:
  gy, gx = np.gradient(_blur(x, sigma))
  return np.hypot(gx, gy)


def _corr(a: np.ndarray, b: np.ndarray) -> float:
  a, b = a - a.mean(), b - b.mean()
  return float((a * b).sum() / max(np.sqrt((a * a).sum() * (b * b).sum()), 1e-12))


def shared_structure(bubble_tiles: list[np.ndarray], structures: list[np.ndarray]) -> dict:
  """How much the two views of one grasp have in common.

  Method: the Bubble tile's GelSlim part (`GELSLIM_IN_BUBBLE`), resized to the
  GelSlim tile, gives an edge map |grad| (after a Gaussian of 2 % of the tile);
  the GelSlim's is its structure map (which is already high where the gel
  tilts), smoothed the same way. matched = median over the grid of the Pearson
  correlation of a pair's two maps; unmatched = the same over all pairs of
  different grasps; shared = matched - unmatched.
  """
  shape = structures[0].shape
  sigma = 0.02 * shape[1]
  b = [_edges(bubble_view_of_gelslim(t.mean(-1) if t.ndim == 3 else t, shape), sigma)
       for t in bubble_tiles]
  g = [_blur(s, sigma) for s in structures]
  n = len(b)
  corr = np.array([[_corr(b[i], g[j]) for j in range(n)] for i in range(n)])
  matched = np.diag(corr)
  unmatched = corr[~np.eye(n, dtype=bool)]
  return {"matched": float(np.median(matched)), "unmatched": float(np.median(unmatched)),
          "shared": float(np.median(matched) - np.median(unmatched)),
          "per_tile": [float(c) for c in matched]}
