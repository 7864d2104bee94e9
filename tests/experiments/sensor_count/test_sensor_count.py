"""The sensor-count study: its compute budget and its verdicts (the tiny preset end to end:
test_sensor_count_slow.py)."""

from __future__ import annotations

import math

import pytest

from experiments import common
from experiments.sensor_count import run as sensor_count
from experiments.sensor_count import report


def _study(preset="tiny"):
  return common.load_preset("sensor_count", preset, "test")


def test_every_model_encodes_the_same_number_of_images():
  study = _study("reference")
  assert [m[0] for m in study.models] == ["bubble_gelslim", "all_three", "digit_bridge"]
  two = sensor_count.examples_per_run(study, 2, 4836)
  three = sensor_count.examples_per_run(study, 3, 4836)
  assert (two, three) == (72540, 48360)  # 15 and 10 passes over 4,836 pairs.
  assert 2 * two == 3 * three
  # The equal-steps check: every model the two-sensor model's length.
  assert sensor_count.examples_per_run(study, 3, 4836, "steps") == two
  with pytest.raises(ValueError, match="budget"):
    sensor_count.examples_per_run(study, 3, 4836, "epochs")
  config = sensor_count.run_config(study, study.models[2], 43, "/data", 4836)
  assert config.model.sensors == ("bubble", "gelslim", "digit")
  assert config.loss.pairs == "bubble-digit,gelslim-digit" and config.seed == 43
  assert "sensor_pairs" in config.evals


def _runs(values, halfwidth=0.0, chance=10.0):
  return [{"unseen_grasps/across": v, "unseen_grasps/across_ci_low": v - halfwidth,
           "unseen_grasps/across_ci_high": v + halfwidth, "unseen_grasps/chance": chance}
          for v in values]


def test_verdicts_follow_the_two_standard_error_rule():
  summaries = {"all_three": _runs([50, 52, 54]), "bubble_gelslim": _runs([40, 41, 42])}
  r = report.compare(summaries, "all_three", "bubble_gelslim", "unseen_grasps/across")
  # Written out: seed variances 4 and 1 (ddof 1), over 3 seeds each.
  assert r["difference"] == pytest.approx(11.0)
  assert r["standard_error"] == pytest.approx(math.sqrt(4 / 3 + 1 / 3))
  assert r["verdict"] == report.BETTER
  summaries["all_three"] = _runs([41, 43, 45])
  assert report.compare(summaries, "all_three", "bubble_gelslim",
                        "unseen_grasps/across")["verdict"] == report.NO_DIFFERENCE
  # The bootstrap half-width (1.96 * 5 here) widens the interval of the mean.
  bridge = {"digit_bridge": _runs([12, 13, 14], halfwidth=1.959964 * 5)}
  r = report.above_chance(bridge, "digit_bridge", "unseen_grasps")
  half = 1.959964 * math.sqrt((1.0 + 25.0) / 3)
  assert r["interval"] == pytest.approx([13 - half, 13 + half])
  assert r["verdict"] == report.NO_TRANSFER  # 13 - 5.77 < 10.
  bridge = {"digit_bridge": _runs([30, 31, 32], halfwidth=1.959964 * 5)}
  assert report.above_chance(bridge, "digit_bridge", "unseen_grasps")["verdict"] == \
      report.TRANSFER
