r"""Our simulated frames against the CTTP authors' real sample figures.

  python -m data_prep.validation.sim_vs_real render --out /tmp/new            # our frames, drawn as theirs
  (another simulator: the same command from its checkout, with this package copied in)
  python -m data_prep.validation.sim_vs_real compare --sim old=/tmp/old --sim new=/tmp/new \
      --json /tmp/sim_vs_real.json --figure docs/images/sim_vs_real.png

`render` draws 16 simulated right-finger pairs exactly as the authors drew
theirs (tests/dataset_check.py, with their `dataset_1` transforms): Bubble
imprint resized to 224 x 224 and normalised with the real mean/std; GelSlim
(frame - reference) / 255 rotated 180 degrees, resized and normalised per
channel; each batch laid out by make_grid(nrow=4, padding=2, normalize=True)
and shown with matplotlib in a default 640 x 480 figure, the GelSlim grid at
alpha 0.8 over the Bubble's. `compare` cuts every figure into tiles, undoes
the overlay, and measures real and simulated tiles with the same functions
(`frame_measures.py`). The real figures are read from --real-dir (default
../shared/reference/authors_samples beside the repository) and are never
copied; cite them as MMintLab/CTTP, tests/dataset_check/<file>.
"""

from __future__ import annotations

import argparse
import json
import os

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
import numpy as np  # pylint: disable=g-import-not-at-top

from data_prep.validation import frame_measures as fm  # pylint: disable=g-import-not-at-top

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_REAL_DIR = os.path.join(REPO, "..", "shared", "reference", "authors_samples")
BUBBLE_PNG, GELSLIM_PNG = "bubbles_img.png", "gelslim_diff.png"
# The authors' dataset_1 normalisation (their config/datasets_config.yaml; docs/paper_settings.md §1).
BUBBLE_MEAN, BUBBLE_STD = 0.0048, 0.0047
GELSLIM_MEAN = np.array([-0.0107, -0.0063, -0.0087], np.float32)
GELSLIM_STD = np.array([0.0687, 0.0428, 0.0576], np.float32)
TRAINING_TOOLS = ("pattern_01_2_lines_angle_1", "pattern_02_2_lines_angle_2",
                  "pattern_03_2_lines_angle_3", "pattern_04_3_lines_angle_1",
                  "pattern_06_5_lines_angle_1", "pattern_31_rod", "pattern_32", "pattern_33",
                  "pattern_37")


# ------------------------------------------------------------------- drawing


def make_grid(batch: np.ndarray, nrow: int = 4, pad: int = 2) -> np.ndarray:
  """torchvision.utils.make_grid(batch, nrow, padding=pad, normalize=True) for
  (N, H, W, C) numpy: min-max over the whole batch, zero padding."""
  lo, hi = float(batch.min()), float(batch.max())
  batch = (batch - lo) / max(hi - lo, 1e-12)
  n, h, w, c = batch.shape
  cols = min(nrow, n)  # As torchvision: fewer images than nrow make fewer columns.
  rows = -(-n // cols)
  grid = np.zeros((rows * (h + pad) + pad, cols * (w + pad) + pad, c), np.float32)
  for i, tile in enumerate(batch):
    r, k = divmod(i, cols)
    grid[pad + r * (h + pad):pad + r * (h + pad) + h, pad + k * (w + pad):pad + k * (w + pad) + w] = tile
  return grid


def draw_like_the_authors(bubble_grid: np.ndarray, gelslim_grid: np.ndarray, out_dir: str) -> None:
  """Their two savefig calls: the GelSlim grid drawn at alpha 0.8 over the Bubble's."""
  os.makedirs(out_dir, exist_ok=True)
  plt.figure()
  plt.imshow(bubble_grid, interpolation="antialiased")
  plt.axis("off")
  plt.title("bubbles_img")
  plt.tight_layout()
  plt.savefig(os.path.join(out_dir, BUBBLE_PNG))
  plt.imshow(gelslim_grid, alpha=0.8, interpolation="antialiased")
  plt.axis("off")
  plt.title("gelslim_diff")
  plt.tight_layout()
  plt.savefig(os.path.join(out_dir, GELSLIM_PNG))
  plt.close()


def authors_transforms(imprint: np.ndarray, frame: np.ndarray, ref: np.ndarray, size: int = 224):
  """One pair as their DataLoader yields it (dataset_1): resize, normalise."""
  bubble = cv2.resize(imprint.astype(np.float32), (size, size), interpolation=cv2.INTER_LINEAR)
  bubble = (bubble - BUBBLE_MEAN) / BUBBLE_STD
  diff = ((frame.astype(np.float32) - ref) / 255.0)[::-1, ::-1]  # Their 180-degree rotation.
  diff = cv2.resize(np.ascontiguousarray(diff), (size, size), interpolation=cv2.INTER_AREA)
  return np.repeat(bubble[..., None], 3, -1), (diff - GELSLIM_MEAN) / GELSLIM_STD


def sample_grasps(num_grasps: int, count: int = 16, seed: int = 0):
  """`count` random (tool, grasp) pairs of the training tools, as their shuffled split gives."""
  rng = np.random.default_rng(seed)
  tools = rng.choice(len(TRAINING_TOOLS), count)
  grasps = rng.choice(num_grasps, count, replace=False)
  return [(TRAINING_TOOLS[t], int(g)) for t, g in zip(tools, grasps)]


def cmd_render(args) -> None:
  # Imported here so that PYTHONPATH selects which simulator is drawn.
  from data_prep.simulator import presets  # pylint: disable=g-import-not-at-top
  from data_prep.simulator import simulate  # pylint: disable=g-import-not-at-top
  config = presets.get_preset(args.preset)
  bubbles, gelslims = [], []
  for tool, grasp in sample_grasps(config.num_grasps, seed=args.seed):
    b_rec, g_rec = simulate.simulate_grasp(config, tool, grasp)
    frame, ref = (np.moveaxis(g_rec[k][0], 0, -1) for k in ("gelslim", "gelslim_ref"))
    b, g = authors_transforms(b_rec["bubble_imprint"][0, 0], frame, ref)
    bubbles.append(b)
    gelslims.append(g)
  draw_like_the_authors(make_grid(np.stack(bubbles)), make_grid(np.stack(gelslims)), args.out)
  print(f"Drew {len(bubbles)} pairs from {simulate.__file__} into {args.out}")


# ----------------------------------------------------------------- measuring


def read_figures(directory: str):
  """Bubble tiles (grey) and GelSlim tiles (RGB, overlay undone) of one source."""
  read = lambda name: cv2.imread(os.path.join(directory, name), cv2.IMREAD_COLOR)[..., ::-1]
  for name in (BUBBLE_PNG, GELSLIM_PNG):
    if not os.path.isfile(os.path.join(directory, name)):
      raise SystemExit(f"sim_vs_real: {directory} has no {name} (expected the figure pair "
                       f"{BUBBLE_PNG}, {GELSLIM_PNG})")
  b_fig, g_fig = read(BUBBLE_PNG), read(GELSLIM_PNG)
  b_tiles = fm.cut_tiles(b_fig)
  g_tiles = [fm.unblend(g, b) for g, b in zip(fm.cut_tiles(g_fig), b_tiles)]
  return [t.mean(-1) for t in b_tiles], g_tiles, (b_fig, g_fig)


def measure(directory: str) -> dict:
  """All measurements of one source: per tile, and the median over tiles."""
  b_tiles, g_tiles, _ = read_figures(directory)
  bubble = [fm.bubble_tile(t) for t in b_tiles]
  structure, markers = fm.gelslim_structure(g_tiles)
  gelslim = [fm.gelslim_tile(t, s, m) for t, s, m in zip(g_tiles, structure, markers)]
  pitch = np.nanmedian([g["marker_pitch"] for g in gelslim]) * g_tiles[0].shape[1] / 100
  for g, shift in zip(gelslim, fm.marker_displacement(markers, pitch)):
    g.update(shift)
  for b in bubble:  # Angles: how far from vertical (their medians are meaningless).
    b["edge_tilt"] = 90.0 - abs(b.pop("edge_angle"))
    b["bar_to_edge"] = b.pop("bar_angle")
  shared = fm.shared_structure(b_tiles, structure)
  summary = {}
  for name, rows in (("bubble", bubble), ("gelslim", gelslim)):
    for key in rows[0]:
      if key == "spectrum":
        summary[f"{name}.spectrum"] = np.nanmedian([r[key] for r in rows], axis=0).tolist()
        continue
      values = np.array([r[key] for r in rows], np.float64)
      summary[f"{name}.{key}"] = [float(np.nanpercentile(values, q)) for q in (50, 25, 75)]
  summary.update({f"shared.{k}": v for k, v in shared.items() if k != "per_tile"})
  return {"directory": os.path.abspath(directory), "summary": summary,
          "bubble": bubble, "gelslim": gelslim, "shared_per_tile": shared["per_tile"]}


# What the table shows: (key, label, format).
ROWS = (
    ("bubble.pressed", "Bubble pressed fraction", "{:.2f}"),
    ("bubble.border_pressed", "Bubble pressed in the outer 3 px", "{:.2f}"),
    ("bubble.step", "Bubble body contrast (grid units)", "{:.2f}"),
    ("bubble.sharp_edge_width", "Bubble sharp edge, 10-90 % width (% tile)", "{:.1f}"),
    ("bubble.soft_side_width", "Bubble soft side, 10-90 % width (% tile)", "{:.0f}"),
    ("bubble.edge_rms", "Bubble sharp edge, RMS off a line (% tile)", "{:.1f}"),
    ("bubble.edge_length", "Bubble sharp edge, length (% tile)", "{:.0f}"),
    ("bubble.edge_offset", "Bubble sharp edge, offset from centre (% tile)", "{:.0f}"),
    ("bubble.edge_tilt", "Bubble sharp edge, tilt from vertical (deg)", "{:.0f}"),
    ("bubble.bar_width", "Bubble bar width (% tile)", "{:.1f}"),
    ("bubble.bar_length", "Bubble bar length (% tile)", "{:.0f}"),
    ("bubble.bar_contrast", "Bubble bar contrast / body contrast", "{:.2f}"),
    ("bubble.noise", "Bubble background noise / body contrast", "{:.3f}"),
    ("bubble.grain", "Bubble noise grain, autocorrelation 0.5 lag (% tile)", "{:.2f}"),
    ("gelslim.band_contrast", "GelSlim band contrast (grid units)", "{:.2f}"),
    ("gelslim.band_width", "GelSlim band width (% tile)", "{:.1f}"),
    ("gelslim.band_area", "GelSlim band area fraction", "{:.2f}"),
    ("gelslim.saturated", "GelSlim saturated pixel fraction", "{:.3f}"),
    ("gelslim.marker_pitch", "GelSlim marker pitch (% tile)", "{:.1f}"),
    ("gelslim.marker_depth", "GelSlim marker depth (grid units, RGB sum)", "{:.2f}"),
    ("gelslim.marker_shift", "GelSlim marker shift between grasps (% tile)", "{:.2f}"),
    ("shared.matched", "Shared: edge-map correlation, same grasp", "{:.2f}"),
    ("shared.unmatched", "Shared: the same, different grasps", "{:.2f}"),
)


def table(results: dict[str, dict]) -> str:
  """Markdown: one row per measurement; median [IQR] over the 16 tiles."""
  names = list(results)
  lines = ["| property | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
  for key, label, fmt in ROWS:
    cells = []
    for name in names:
      v = results[name]["summary"].get(key)
      if v is None:
        cells.append("-")
      elif isinstance(v, list):
        cells.append(f"{fmt.format(v[0])} [{fmt.format(v[1])}, {fmt.format(v[2])}]")
      else:
        cells.append(fmt.format(v))
    lines.append(f"| {label} | " + " | ".join(cells) + " |")
  return "\n".join(lines)


def comparison_figure(sources: dict[str, str], path: str) -> None:
  """Rows Bubble / GelSlim; one column per source, each grid as its figure shows it."""
  cols = len(sources)
  fig, axes = plt.subplots(2, cols, figsize=(3.3 * cols, 6.9), squeeze=False)
  for k, (name, directory) in enumerate(sources.items()):
    _, _, (b_fig, g_fig) = read_figures(directory)
    top, bottom, left, right = fm.grid_box(b_fig)
    b = b_fig[top:bottom, left:right].astype(np.float32) / 255
    g = fm.unblend(g_fig[top:bottom, left:right].astype(np.float32) / 255, b)
    for row, (image, sensor) in enumerate(((b, "Bubble imprint"), (g, "GelSlim diff"))):
      ax = axes[row, k]
      ax.imshow(image, interpolation="nearest")
      ax.set_title(f"{name}: {sensor}", fontsize=9)
      ax.axis("off")
  fig.suptitle("16 right-finger pairs, the authors' transforms and make_grid min-max "
               "(tile i of one grid pairs with tile i of the other).\n"
               "Real: MMintLab/CTTP, tests/dataset_check/bubbles_img.png and gelslim_diff.png "
               "(their alpha-0.8 overlay undone).", fontsize=8)
  fig.tight_layout()
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  fig.savefig(path, dpi=110)
  plt.close(fig)


def cmd_compare(args) -> None:
  real_dir = os.path.abspath(args.real_dir)
  if not os.path.isdir(real_dir):
    raise SystemExit(f"sim_vs_real: --real-dir {real_dir} does not exist; pass the folder "
                     f"holding the authors' {BUBBLE_PNG} and {GELSLIM_PNG}")
  sources = {"real": real_dir}
  for item in args.sim:
    name, sep, directory = item.partition("=")
    if not sep or not name or not directory:
      raise SystemExit(f"sim_vs_real: --sim expects NAME=DIR, got {item!r}")
    sources[name] = directory
  results = {name: measure(directory) for name, directory in sources.items()}
  print(table(results))
  if args.json:
    with open(args.json, "w", encoding="utf-8") as f:
      json.dump(results, f, indent=1)
  if args.figure:
    comparison_figure(sources, args.figure)
    print(f"Wrote {args.figure}")


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  sub = parser.add_subparsers(dest="command", required=True)
  render = sub.add_parser("render", help="draw simulated pairs as the authors drew theirs")
  render.add_argument("--out", required=True)
  render.add_argument("--preset", default="full")
  render.add_argument("--seed", type=int, default=0)
  compare = sub.add_parser("compare", help="measure the real and simulated figures")
  compare.add_argument("--real-dir", default=DEFAULT_REAL_DIR)
  compare.add_argument("--sim", action="append", default=[], metavar="NAME=DIR")
  compare.add_argument("--json")
  compare.add_argument("--figure")
  args = parser.parse_args(argv)
  {"render": cmd_render, "compare": cmd_compare}[args.command](args)


if __name__ == "__main__":
  main()
