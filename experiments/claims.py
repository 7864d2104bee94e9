"""Verdicts on the paper's two batch-size claims that noise cannot flatter.

Each claim compares the largest batch with the mean over the smaller ones. The
difference counts only when it exceeds twice its standard error, which adds
two sources of noise: the spread over seeds (training noise) and the bootstrap
interval over test grasps (which test grasps happened to be drawn).
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

REPRODUCED = "reproduced"
NOT_DETECTED = "not detected at this noise level"
CONTRADICTED = "contradicted"
Z_95 = 1.959964


def _variance_of_mean(values: Sequence[float], halfwidths: Sequence[float]) -> float:
  """Variance of the mean over runs: the seed spread plus the per-run bootstrap variance."""
  n = len(values)
  seed_var = float(np.var(values, ddof=1)) if n > 1 else 0.0
  boot_var = float(np.mean([(h / Z_95) ** 2 for h in halfwidths])) if halfwidths else 0.0
  return (seed_var + boot_var) / n


# The range of an accuracy in percent, where every interval of one is shown.
PERCENT = (0.0, 100.0)


def mean_interval(values: Sequence[float], halfwidths: Sequence[float],
                  bounds: tuple[float, float] | None = None) -> tuple[float, float]:
  """95% interval of the mean over runs (normal approximation, both noise sources),
  clipped to `bounds` (PERCENT for an accuracy in %: the normal approximation around
  a mean near 0 or 100 would reach past them; docs/decisions.md, session 8)."""
  half = Z_95 * math.sqrt(_variance_of_mean(values, halfwidths))
  low, high = float(np.mean(values)) - half, float(np.mean(values)) + half
  if bounds is not None:
    low, high = max(low, bounds[0]), min(high, bounds[1])
  return low, high


def detected(difference: float, standard_error: float) -> int:
  """+1 or -1 where a difference lies beyond twice its standard error (the sign of it), 0
  where it does not: the one rule every verdict of the studies applies."""
  if abs(difference) <= 2 * standard_error:
    return 0
  return 1 if difference > 0 else -1


def compare_largest(values: Mapping[int, Sequence[float]], halfwidths: Mapping[int, Sequence[float]],
                    paper_sign: int) -> dict:
  """values: {batch: [figure per seed]}; halfwidths: {batch: [95% CI half-width per seed]}.

  paper_sign is +1 where the paper says the largest batch is higher (within-sensor
  accuracy rises), -1 where it says lower (across-sensor accuracy drops at 256).
  """
  sizes = sorted(values)
  if len(sizes) < 2:
    raise ValueError(f"a claim needs at least two batch sizes, got {sizes}")
  largest, rest = sizes[-1], sizes[:-1]
  rest_values = [v for bs in rest for v in values[bs]]
  rest_halfwidths = [h for bs in rest for h in halfwidths.get(bs, [])]
  difference = float(np.mean(values[largest]) - np.mean(rest_values))
  se = math.sqrt(_variance_of_mean(values[largest], halfwidths.get(largest, []))
                 + _variance_of_mean(rest_values, rest_halfwidths))
  sign = detected(difference, se)
  word = NOT_DETECTED if sign == 0 else REPRODUCED if sign == paper_sign else CONTRADICTED
  return {"verdict": word, "largest_batch": largest, "difference": difference,
          "standard_error": se, "largest_mean": float(np.mean(values[largest])),
          "smaller_mean": float(np.mean(rest_values))}


def contrast(plus: Sequence[tuple[Sequence[float], Sequence[float]]],
             minus: Sequence[tuple[Sequence[float], Sequence[float]]]) -> tuple[float, float]:
  """(difference, standard error) of the sum of the group means of `plus` minus that of
  `minus`; each group is (values per run, 95% half-widths per run), its noise that of
  `mean_interval`, the groups taken as independent."""
  difference = (sum(float(np.mean(v)) for v, _ in plus)
                - sum(float(np.mean(v)) for v, _ in minus))
  se = math.sqrt(sum(_variance_of_mean(v, h) for v, h in (*plus, *minus)))
  return difference, se
