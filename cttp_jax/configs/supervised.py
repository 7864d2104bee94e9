r"""Supervised upper bounds: a CTTP config's model trained on tool labels.

  cttp-train --config cttp_jax/configs/supervised.py:sensors=bubble --data-dir DATA --workdir W
  cttp-train --config cttp_jax/configs/supervised.py:sensors=both,base=tiny,batch_size=32 ...
  cttp-eval --workdir W --data-dir DATA

The same encoder, data, image size and training length as the base config
(`base`: reference (default) or tiny; every other argument goes to it), but the
projection head's outputs are tool logits trained with cross-entropy
(losses.tool_cross_entropy) instead of the contrastive loss. Argument `sensors`:
  bubble, gelslim: labels of that sensor only, its within-sensor ceiling (both
      sensors still run through the encoder with per-sensor BatchNorm; only the
      named one gets a gradient);
  both (default): one classifier for both sensors' frames, a ceiling for
      across-sensor transfer.
Expected: docs/reports/scaling/report.md "Upper bounds" (the linear probe on h of cttp-eval).
"""

from typing import Mapping

from cttp_jax import losses
from data_prep import sensors as sensors_lib
from cttp_jax.configs import loader
from cttp_jax.configs import reference
from cttp_jax.configs import tiny

BASES = {"reference": reference, "tiny": tiny}
NUM_TOOLS = 12  # One logit per tool of the simulated and the real datasets.


def get_config(arg=None):
  rest = dict(arg) if isinstance(arg, Mapping) else loader.as_mapping(arg or "")
  own = {key: str(rest.pop(key, default))
         for key, default in {"sensors": "both", "base": "reference"}.items()}
  if own["sensors"] not in ("both",) + sensors_lib.TOUCH2TOUCH:
    raise loader.ConfigError(f"config argument 'sensors' must be both or one of "
                             f"{', '.join(sensors_lib.TOUCH2TOUCH)}; got {own['sensors']!r}")
  if own["base"] not in BASES:
    raise loader.ConfigError(f"config argument 'base' must be one of {', '.join(BASES)}; "
                             f"got {own['base']!r}")
  c = BASES[own["base"]].get_config(rest or None)
  c.loss.name = losses.SUPERVISED
  c.loss.sensors = sensors_lib.TOUCH2TOUCH if own["sensors"] == "both" else (own["sensors"],)
  c.model.head_out_dim = NUM_TOOLS
  return c
