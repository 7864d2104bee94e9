"""Simulator: determinism, physical sanity, and agreement between the sensors.

The agreement tests compare each sensor's *measured* contact (centroid and
orientation of the pressed region) with the commanded pose and with each
other, using only the known mounting transform (180 degrees for the GelSlim)
and the two fields of view.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from data_prep import pose as pose_lib
from data_prep.simulator import bubble as bubble_lib
from data_prep.simulator import contact as contact_lib
from data_prep.simulator import digit as digit_lib
from data_prep.simulator import gelslim as gelslim_lib
from data_prep.simulator import presets
from data_prep.simulator import simulate
from data_prep.simulator import tools as tools_lib

FULL = presets.get_preset("full")
TINY, TINY3 = presets.get_preset("tiny"), presets.get_preset("tiny3")
ROD = tools_lib.get_tool("pattern_31_rod")


def test_same_seed_same_bytes_and_order_independence():
  a = simulate.simulate_grasp(FULL, "pattern_32", 5)
  simulate.simulate_grasp(FULL, "pattern_33", 7)  # Interleave another grasp.
  b = simulate.simulate_grasp(FULL, "pattern_32", 5)
  for rec_a, rec_b in zip(a, b):
    assert rec_a.keys() == rec_b.keys()
    for key in rec_a:
      assert rec_a[key].tobytes() == rec_b[key].tobytes(), key
  other_seed = dataclasses.replace(FULL, seed=1)
  c = simulate.simulate_grasp(other_seed, "pattern_32", 5)
  assert a[0]["bubble_imprint"].tobytes() != c[0]["bubble_imprint"].tobytes()
  # One finger renders the same whether or not the other one is rendered.
  finger = simulate.render_finger(FULL, "pattern_32", 5, 1)
  np.testing.assert_array_equal(finger["imprint"], a[0]["bubble_imprint"][1, 0])
  np.testing.assert_array_equal(np.moveaxis(finger["frame"], -1, 0), a[1]["gelslim"][1])


def test_records_have_the_real_format():
  bubble, gelslim = simulate.simulate_grasp(FULL, "pattern_01_2_lines_angle_1", 0)
  assert bubble["bubble_imprint"].shape == (2, 1, 140, 175)
  assert bubble["bubble_depth_ref"].shape == (2, 1, 140, 175)
  assert bubble["K"].shape == (2, 3, 3)
  assert gelslim["gelslim"].shape == (2, 3, 320, 427)
  assert gelslim["gelslim"].dtype == np.uint8
  for rec in (bubble, gelslim):
    assert rec["finger_tr_quat"].shape == (2, 7)
    assert rec["tool_tr_quat"].shape == (7,)
    for key in ("theta", "x", "y"):
      assert np.ndim(rec[key]) == 0
  np.testing.assert_allclose(np.linalg.norm(bubble["bubbles_tr_quat"][:, 3:], axis=1), 1, atol=1e-6)


def test_statistics_close_to_the_real_data():
  imprints, diffs = [], []
  for tool in tools_lib.TOOL_NAMES:
    for grasp in (3, 700, 1300):
      b, g = simulate.simulate_grasp(FULL, tool, grasp)
      imprints.append(b["bubble_imprint"])
      diffs.append((g["gelslim"].astype(np.float32) - g["gelslim_ref"]) / 255)
  imprint, diff = np.stack(imprints), np.stack(diffs)
  # Real: mean 0.0048, std 0.0047 (docs/paper_settings.md §1).
  assert 0.0035 < imprint.mean() < 0.0065
  assert 0.0035 < imprint.std() < 0.0070
  # Real per-channel diff std 0.0687 / 0.0428 / 0.0576.
  std = diff.std(axis=(0, 1, 3, 4))
  assert np.all((std > 0.035) & (std < 0.085)), std
  assert np.all(np.abs(diff.mean(axis=(0, 1, 3, 4))) < 0.02)


def _contact(tool=ROD, y=0.0, z=0.0, theta=0.0, finger=0):
  return contact_lib.Contact(tool=tool, y_mm=y, z_mm=z, theta_deg=theta, finger=finger)


def test_bubble_imprint_zero_outside_contact_and_grows_with_press():
  params = bubble_lib.BubbleParams()
  c = _contact(y=2.0, theta=10.0)
  rng = lambda: np.random.default_rng(0)
  soft = bubble_lib.render(c, 8.0, rng(), params)
  hard = bubble_lib.render(c, 14.0, rng(), params)
  _, inside = contact_lib.face_on_grid(c, params.grid)
  # Far from the rod (10 mm beyond its footprint): only bulge and noise.
  u, v = params.grid.coords()
  a = np.radians(c.theta_deg)
  across = np.abs(np.cos(a) * (u - c.y_mm) + np.sin(a) * (-v - c.z_mm))
  far = across > tools_lib.ROD_RADIUS + 10
  assert np.abs(hard[far]).mean() < 1.5e-3
  assert hard[inside].mean() > 5e-3
  assert hard[inside].mean() > soft[inside].mean() + 2e-3


def test_gelslim_diff_zero_away_from_contact():
  params = gelslim_lib.GelSlimParams()
  # The same capture (same noise) with the rod pressed and with nothing in view:
  # they differ only near the rod. (The diff against the session reference is
  # not zero anywhere: its creep-blurred markers leave dark dots everywhere.)
  pressed = gelslim_lib.render(_contact(y=3.0), 0.8, np.random.default_rng(0), params)
  free = gelslim_lib.render(_contact(y=300.0), 0.8, np.random.default_rng(0), params)
  change = np.abs(pressed.astype(np.float32) - free).sum(-1)[::-1, ::-1] / 255
  u, _ = params.grid.coords()
  near = np.abs(u - 3.0) < 3.0
  far = np.abs(u - 3.0) > 7.0
  assert change[far].mean() < 0.01
  assert change[near].mean() > 10 * change[far].mean()
  ref = gelslim_lib.reference(0, np.random.default_rng(1), params)
  diff = (free.astype(np.float32) - ref) / 255
  assert np.abs(diff.mean(axis=(0, 1))).max() < 0.01  # No contact: no change on average.


def _moments(weight: np.ndarray, y: np.ndarray, z: np.ndarray):
  """Centroid and principal-axis angle (deg, of the long axis) in grasp (y, z)."""
  w = weight / weight.sum()
  cy, cz = (w * y).sum(), (w * z).sum()
  cov = np.array([[(w * (y - cy) ** 2).sum(), (w * (y - cy) * (z - cz)).sum()],
                  [(w * (y - cy) * (z - cz)).sum(), (w * (z - cz) ** 2).sum()]])
  evals, evecs = np.linalg.eigh(cov)
  axis = evecs[:, np.argmax(evals)]
  angle = np.degrees(np.arctan2(axis[1], axis[0]))
  return np.array([cy, cz]), angle


def _axis_angle_error(a, b):
  """Difference of two undirected axis angles, in degrees, in [0, 90]."""
  d = (a - b) % 180.0
  return min(d, 180.0 - d)


# Poses whose rod lies within 4 mm of the grasp centre: the GelSlim's view is
# 21 x 15.75 mm, and the broad bands either side of a strip any closer to its
# edge are clipped unevenly, which biases a centroid.
@pytest.mark.parametrize("y,z,theta,finger", [(0.0, 0.0, 0.0, 0), (3.0, -2.0, 20.0, 0),
                                              (-3.0, 3.0, -25.0, 0), (2.5, 1.0, 12.0, 1),
                                              (-2.0, -3.0, -15.0, 1)])
def test_sensors_agree_on_contact_centroid_and_orientation(y, z, theta, finger):
  config = FULL
  c = _contact(y=y, z=z, theta=theta, finger=finger)
  rng = np.random.default_rng(1)
  imprint = bubble_lib.render(c, config.bubble_press_mm, rng, config.bubble)
  # The GelSlim's change is taken against the same capture with nothing in
  # view, which leaves out the markers' residual that every diff shows.
  frame = gelslim_lib.render(c, config.gelslim_press_mm, np.random.default_rng(2), config.gelslim)
  free = gelslim_lib.render(dataclasses.replace(c, y_mm=300.0), config.gelslim_press_mm,
                            np.random.default_rng(2), config.gelslim)

  def grasp_coords(grid, centre=(0.0, 0.0)):
    # Image (u, v) from the grasp centre -> grasp (y, z); the left finger's
    # image is flipped in v (contact.py).
    u, v = grid.coords()
    u, v = u + centre[0], v + centre[1]
    return u, (v if finger == 1 else -v)

  # Bubble: the strongly pressed strip; GelSlim: the strip of large change,
  # after undoing the known 180 degree mounting rotation. Orientation is
  # measured in a disc around the grasp centre (isotropic clipping);
  # the offset in the GelSlim's field of view, where clipping by the window's
  # edges keeps the strip's cross-section symmetric.
  half_rows, half_cols = np.array(config.gelslim.grid.extent_mm) / 2
  def measure(weight, y, z):
    disc = y**2 + z**2 < 8.0**2
    window = (np.abs(z) < half_rows) & (np.abs(y) < half_cols)
    _, angle = _moments(np.where(disc, weight, 0.0), y, z)
    centre, _ = _moments(np.where(window, weight, 0.0), y, z)
    return centre, angle

  b_y, b_z = grasp_coords(config.bubble.grid, config.bubble.centre_mm[finger])
  b_window = (np.abs(b_z) < half_rows) & (np.abs(b_y) < half_cols)
  strip = imprint > 0.6 * imprint[b_window].max()
  b_centre, b_angle = measure(np.where(strip, imprint, 0.0), b_y, b_z)
  g_y, g_z = grasp_coords(config.gelslim.grid)
  diff = np.abs(frame.astype(np.float32) - free).sum(-1)[::-1, ::-1] / 255
  g_centre, g_angle = measure(np.where(diff > 0.15, diff, 0.0), g_y, g_z)

  # Truth: the rod's axis is the face's t axis, rotated by theta about x.
  axis_angle = 90.0 + theta
  normal = np.array([np.cos(np.radians(theta)), np.sin(np.radians(theta))])
  offset_true = normal @ np.array([y, z])
  for centre, angle, tol_mm, tol_deg in ((b_centre, b_angle, 1.0, 3.0),
                                          (g_centre, g_angle, 0.6, 3.0)):
    assert _axis_angle_error(angle, axis_angle) < tol_deg
    assert abs(normal @ centre - offset_true) < tol_mm
  assert _axis_angle_error(b_angle, g_angle) < 4.0
  assert abs(normal @ (b_centre - g_centre)) < 1.0


def test_both_sensors_show_the_face_edge_where_the_geometry_puts_it():
  """A flat face with one ridge far from the profile row: the Bubble's imprint
  rises sharply at the face's edge and falls gently on the far side; the
  GelSlim's strongest change runs along the same edge."""
  tool = tools_lib.Tool("test_one_ridge", "lines", "ridge", 1, 90.0, 1.0)  # Ridge along t = 0.
  c = contact_lib.Contact(tool=tool, y_mm=0.0, z_mm=-8.0, theta_deg=0.0, finger=0)
  bubble = FULL.bubble
  imprint = bubble_lib.render(c, FULL.bubble_press_mm, np.random.default_rng(0), bubble)
  u, v = bubble.grid.coords()
  u = u + bubble.centre_mm[0][0]
  v = v + bubble.centre_mm[0][1]
  profile = imprint[np.abs(v[:, 0]) < 2.0].mean(0)  # Grasp z = 0: 8 mm from the ridge.
  top = profile.max()
  inner = tools_lib.EDGE_S + tools_lib.EDGE_ROUND
  assert profile[u[0] < tools_lib.EDGE_S - 5].max() < 0.2 * top  # Off the face: free membrane.
  assert profile[(u[0] > inner) & (u[0] < inner + 6)].min() > 0.6 * top
  rise = np.ptp(u[0][(profile > 0.1 * top) & (profile < 0.9 * top) & (u[0] < inner + 3)])
  fall = np.ptp(u[0][(profile > 0.1 * top) & (profile < 0.9 * top) & (u[0] > inner + 3)])
  assert rise < 0.3 * fall
  steepest_bubble = u[0][np.argmax(np.gradient(profile))]
  gel = FULL.gelslim
  pressed = gelslim_lib.render(c, FULL.gelslim_press_mm, np.random.default_rng(1), gel)
  free = gelslim_lib.render(dataclasses.replace(c, y_mm=300.0), FULL.gelslim_press_mm,
                            np.random.default_rng(1), gel)
  change = np.abs(pressed.astype(np.float32) - free).sum(-1)[::-1, ::-1]
  gu, gv = gel.grid.coords()
  column = change[np.abs(gv[:, 0]) < 2.0].mean(0)
  steepest_gel = gu[0][np.argmax(column)]
  for x in (steepest_bubble, steepest_gel):
    assert tools_lib.EDGE_S - 1.0 < x < inner + 1.0, x
  assert abs(steepest_bubble - steepest_gel) < 2.5


def test_gelslim_field_of_view_is_a_quarter_of_the_bubble():
  b, g = FULL.bubble.grid.extent_mm, FULL.gelslim.grid.extent_mm
  ratios = np.array(g) / np.array(b)
  assert np.all((ratios > 0.22) & (ratios < 0.30)), ratios


def test_pose_conventions_against_explicit_matrices():
  theta, x, y = 0.3, 0.004, -0.002
  # Grasp-in-object as a homogeneous matrix, with y = -x, z = -y (docs/paper_settings.md §1).
  c, s = np.cos(theta), np.sin(theta)
  grasp_in_object = np.array([[c, -s, -x], [s, c, -y], [0, 0, 1]])
  object_in_grasp = np.linalg.inv(grasp_in_object)
  expected = {"y_mm": object_in_grasp[0, 2] * 1e3, "z_mm": object_in_grasp[1, 2] * 1e3,
              "theta_deg": np.degrees(np.arctan2(object_in_grasp[1, 0], object_in_grasp[0, 0]))}
  got = pose_lib.inhand_pose_from_raw(theta, x, y)
  for k in expected:
    assert got[k] == pytest.approx(expected[k], abs=1e-9)
  back = pose_lib.raw_from_inhand_pose(**got)
  assert back == pytest.approx({"theta": theta, "x": x, "y": y}, abs=1e-12)


def test_grasp_grid_like_the_real_one():
  assert FULL.num_grasps == 1344
  poses = [simulate.commanded_pose(FULL, i) for i in range(FULL.num_grasps)]
  assert len({p["theta_deg"] for p in poses}) == 21
  assert len({(p["y_mm"], p["z_mm"]) for p in poses}) == 64
  with pytest.raises(ValueError, match="grasp_index"):
    simulate.commanded_pose(FULL, 1344)
  with pytest.raises(ValueError, match="num_positions"):
    simulate.SimConfig(num_positions=0)
  with pytest.raises(ValueError, match="Unknown tool"):
    tools_lib.get_tool("pattern_99")


def test_tools_share_families_and_split_like_the_real_set():
  families = [t.family for t in tools_lib.TOOLS]
  assert len(tools_lib.TOOLS) == 12 and families.count("lines") == 6
  assert len(tools_lib.SEEN_TOOLS) == 9 and len(tools_lib.UNSEEN_TOOLS) == 3
  two_lines = [t for t in tools_lib.TOOLS if t.family == "lines" and t.num_lines == 2]
  assert len({t.angle_deg for t in two_lines}) == 3


def test_digit_presets_add_a_third_sensor_at_the_same_field_of_view():
  expected = {"full3": (320, 240), "demo3": (120, 90), "large3": (120, 90), "tiny3": (48, 36)}
  for name, shape in expected.items():
    config = presets.get_preset(name)
    two = presets.get_preset(name[:-1])
    assert two.digit is None
    assert config.digit.grid.shape == shape
    np.testing.assert_allclose(config.digit.grid.extent_mm, (32.0, 24.0))
    assert dataclasses.replace(config, digit=None) == two
  assert digit_lib.DIGIT_ROTATE_K == 1
  assert digit_lib.DigitParams().view_grid.shape == (240, 320)


def test_digit_shapes_dtypes_and_determinism():
  capture = simulate.render_finger(TINY3, "pattern_32", 5, 1)
  for key in ("digit", "digit_ref"):
    assert capture[key].shape == (48, 36, 3) and capture[key].dtype == np.uint8, key
  again = simulate.render_finger(TINY3, "pattern_32", 5, 1)
  for key in capture:
    assert capture[key].tobytes() == again[key].tobytes(), key
  params = digit_lib.DigitParams()
  c = _contact(y=2.0, theta=10.0)
  a = digit_lib.render(c, 1.0, np.random.default_rng(3), params)
  b = digit_lib.render(c, 1.0, np.random.default_rng(3), params)
  assert a.shape == (320, 240, 3) and a.dtype == np.uint8
  assert a.tobytes() == b.tobytes()
  assert a.tobytes() != digit_lib.render(c, 1.0, np.random.default_rng(4), params).tobytes()
  ref = digit_lib.reference(0, np.random.default_rng(0), params)
  assert ref.shape == (320, 240, 3) and ref.dtype == np.uint8
  # A lit gel: bright, not saturated, every channel well above black.
  assert 100 < ref.mean() < 220 and ref.min() > 30 and ref.max() < 255


def test_digit_contact_changes_the_frame_near_the_contact_only():
  params = digit_lib.DigitParams()
  rng = lambda: np.random.default_rng(0)
  pressed = digit_lib.render(_contact(y=3.0), 1.2, rng(), params).astype(np.float32)
  free = digit_lib.render(_contact(y=300.0), 1.2, rng(), params).astype(np.float32)
  ref = digit_lib.reference(0, np.random.default_rng(1), params).astype(np.float32)
  # Back in the Bubble's frame, where the rod is the vertical strip at u = 3 mm.
  change = np.rot90(np.abs(pressed - free).sum(-1), k=digit_lib.DIGIT_ROTATE_K) / 255
  u, _ = params.view_grid.coords()
  near, far = np.abs(u - 3.0) < 3.0, np.abs(u - 3.0) > 8.0
  assert change[far].mean() < 0.01
  assert change[near].mean() > 0.1
  # Against the session reference: a clear change at the contact; none on
  # average without one (the reference has no markers to leave a residual).
  diff_pressed = np.rot90(np.abs(pressed - ref).sum(-1), k=digit_lib.DIGIT_ROTATE_K) / 255
  assert diff_pressed[near].mean() > 5 * diff_pressed[far].mean()
  assert np.abs((free - ref).mean(axis=(0, 1))).max() / 255 < 0.005


def _high_frequency_power(image: np.ndarray, pitch_mm: float, cutoff_per_mm: float = 0.4) -> float:
  """Mean square (DN^2) of the grey image's spatial frequencies above the cutoff (Parseval)."""
  grey = image.astype(np.float64).mean(-1)
  grey -= grey.mean()
  power = np.abs(np.fft.fft2(grey)) ** 2 / grey.size ** 2
  fy = np.fft.fftfreq(grey.shape[0], d=pitch_mm)[:, None]
  fx = np.fft.fftfreq(grey.shape[1], d=pitch_mm)[None, :]
  return float(power[np.hypot(fy, fx) > cutoff_per_mm].sum())


def test_digit_reference_is_smooth_without_markers():
  digit, gelslim = digit_lib.DigitParams(), gelslim_lib.GelSlimParams()
  digit_ref = digit_lib.reference(0, np.random.default_rng(0), digit)
  gelslim_ref = gelslim_lib.reference(0, np.random.default_rng(0), gelslim)
  digit_hf = _high_frequency_power(digit_ref, digit.grid.pitch_mm)
  gelslim_hf = _high_frequency_power(gelslim_ref, gelslim.grid.pitch_mm)
  # Only camera noise (std noise_dn per channel, about noise_dn^2 / 3 in grey) is left.
  assert digit_hf < 1.5 * digit.noise_dn ** 2 / 3
  assert digit_hf < 0.02 * gelslim_hf, (digit_hf, gelslim_hf)


def test_adding_the_digit_leaves_bubble_and_gelslim_bits_unchanged():
  for tool, grasp, finger in (("pattern_32", 0, 0), ("pattern_31_rod", 17, 1),
                              ("pattern_01_2_lines_angle_1", 41, 0)):
    two = simulate.render_finger(TINY, tool, grasp, finger)
    three = simulate.render_finger(TINY3, tool, grasp, finger)
    assert set(two) == {"imprint", "depth_ref", "frame", "frame_ref"}
    assert set(three) == set(two) | {"digit", "digit_ref"}
    for key in two:
      assert two[key].dtype == three[key].dtype and two[key].shape == three[key].shape, key
      assert two[key].tobytes() == three[key].tobytes(), (tool, grasp, finger, key)
  # The record format stays the real two-sensor one.
  for rec_two, rec_three in zip(simulate.simulate_grasp(TINY, "pattern_33", 3),
                                simulate.simulate_grasp(TINY3, "pattern_33", 3)):
    assert rec_two.keys() == rec_three.keys()
    for key in rec_two:
      assert rec_two[key].tobytes() == rec_three[key].tobytes(), key


def _centroid_mm(weight: np.ndarray, grid: contact_lib.SensorGrid, centre=(0.0, 0.0),
                 window_mm=(15.75, 21.0)):
  """Centroid (u, v) in mm from the grasp centre of a weight in a grid's frame,
  within a window (height, width) around the grasp centre that every sensor
  sees (by default the GelSlim's view), so the views' sizes do not bias it."""
  u, v = grid.coords()
  u, v = u + centre[0], v + centre[1]
  inside = (np.abs(v) < window_mm[0] / 2) & (np.abs(u) < window_mm[1] / 2)
  w = np.where(inside, weight, 0.0)
  w = w / w.sum()
  return np.array([(w * u).sum(), (w * v).sum()])


@pytest.mark.parametrize("finger", [0, 1])
@pytest.mark.parametrize("y,z,theta", [(5.0, 0.0, 0.0), (0.0, 4.0, 90.0)])
def test_off_centre_contact_lands_on_the_same_side_in_all_three_sensors(y, z, theta, finger):
  """A rod off the grasp centre, in each sensor turned back into the Bubble's
  frame by its known mount rotation (GelSlim: 180 degrees; DIGIT: np.rot90
  by DIGIT_ROTATE_K), sits on the side the geometry puts it: u = y, and
  v = -z on the right finger, +z on the left (contact.py)."""
  config = presets.get_preset("full3")
  c = _contact(y=y, z=z, theta=theta, finger=finger)
  away = dataclasses.replace(c, y_mm=300.0, z_mm=300.0)
  imprint = bubble_lib.render(c, config.bubble_press_mm, np.random.default_rng(0), config.bubble)
  strip = np.where(imprint > 0.5 * imprint.max(), imprint, 0.0)

  def change(render, params):
    pressed = render(c, 1.0, np.random.default_rng(1), params).astype(np.float32)
    free = render(away, 1.0, np.random.default_rng(1), params).astype(np.float32)
    diff = np.abs(pressed - free).sum(-1)
    return np.where(diff > 0.2 * diff.max(), diff, 0.0)

  gelslim = change(gelslim_lib.render, config.gelslim)[::-1, ::-1]
  # One counter-clockwise quarter turn, as documented (DIGIT_ROTATE_K = 1).
  digit = np.rot90(change(digit_lib.render, config.digit), k=1)
  assert digit.shape == config.digit.view_grid.shape
  centroids = {
      "bubble": _centroid_mm(strip, config.bubble.grid, config.bubble.centre_mm[finger]),
      "gelslim": _centroid_mm(gelslim, config.gelslim.grid),
      "digit": _centroid_mm(digit, config.digit.view_grid),
  }
  expected = np.array([y, z if finger == 1 else -z])
  for name, centre in centroids.items():
    # The offset's side and rough size; the other axis stays near the centre.
    big = np.argmax(np.abs(expected))
    assert np.sign(centre[big]) == np.sign(expected[big]), (name, centre)
    assert abs(centre[big]) > 0.3 * abs(expected[big]), (name, centre)
    assert abs(centre[1 - big]) < 2.0, (name, centre)


def test_contact_sheet_draws_the_digit(tmp_path):
  from data_prep import contact_sheet  # pylint: disable=g-import-not-at-top
  path = contact_sheet.write_contact_sheet(str(tmp_path / "sheet3.png"), TINY3,
                                           ["pattern_31_rod"], [0])
  with open(path, "rb") as f:
    assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_relief_scale_scales_the_pattern_and_nothing_else():
  """face_relief is the flat face's shape plus relief_scale times the ridge (groove)
  profile, so it is linear in the scale: h(2) - h(1) = 2 (h(1) - h(0.5))."""
  s, t = np.meshgrid(np.linspace(-30, 30, 61), np.linspace(-20, 40, 61))
  for tool in (tools_lib.TOOLS[0], next(x for x in tools_lib.TOOLS if x.kind == "groove")):
    h = {k: tools_lib.face_relief(dataclasses.replace(tool, relief_scale=k), s, t, 3.0)
         for k in (0.5, 1.0, 2.0)}
    assert np.array_equal(h[0.5][1], h[2.0][1])  # The footprint does not change.
    np.testing.assert_allclose(h[2.0][0] - h[1.0][0], 2 * (h[1.0][0] - h[0.5][0]), atol=1e-5)
    assert np.abs(h[2.0][0] - h[1.0][0]).max() > 0.5  # The pattern is there and grows.
    assert tools_lib.max_relief(dataclasses.replace(tool, relief_scale=2.0)) == \
        2 * tools_lib.max_relief(tool)


def test_sensitivity_presets_change_one_thing_of_large():
  """Each sensitivity preset is `large` with only its named fields changed."""
  large = presets.get_preset("large")
  changed = {"xlarge": {"num_positions"}, "large_relief0.5": {"relief_scale"},
             "large_relief2": {"relief_scale"},
             "large_pose0.5": {"theta_range_deg", "y_range_mm", "z_range_mm"}}
  for name, fields in changed.items():
    preset = presets.get_preset(name)
    differ = {f.name for f in dataclasses.fields(preset)
              if getattr(preset, f.name) != getattr(large, f.name)}
    assert differ == fields, name
  assert presets.get_preset("xlarge").num_grasps == simulate.SimConfig().num_grasps  # The real 1344.
  with pytest.raises(ValueError, match="relief_scale must be positive"):
    dataclasses.replace(large, relief_scale=0.0)
