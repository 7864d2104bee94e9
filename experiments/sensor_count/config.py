r"""The sensor-count study (experiments/sensor_count/run.py), one preset per argument.

  cttp-sensors --preset reference --workdir runs/sensors          # builds large3 first
  cttp-sensors --preset demo --workdir runs/sensors_demo
  cttp-sensors --preset tiny --workdir /tmp/sensors_tiny          # seconds per run (tests)

The paper leaves open "whether aligning the latent spaces of more than two
tactile sensors would improve CTTP generalization". Three CTTP models, trained
on a three-sensor simulated dataset (Soft Bubble, GelSlim, DIGIT; docs/sensors.md):

  bubble_gelslim  the paper's: Bubble + GelSlim only;
  all_three       all three sensors, every pair aligned;
  digit_bridge    all three, only the Bubble-DIGIT and GelSlim-DIGIT pairs
                  aligned (config.loss.pairs): the Bubble and the GelSlim are never
                  compared, as positives or as negatives.

A model: (name, its sensors, config.loss.pairs). Same compute per model: every
model encodes the same number of sensor images (`images_per_run`), so the
two-sensor model trains for 3/2 the steps of the three-sensor ones at the same
batch. Each model runs every seed of `seeds` and is evaluated on Bubble <-> GelSlim
(linear probe, retrieval, alignment) and on every ordered pair of its sensors
(the sensor_pairs evaluator's K x K matrices).
Expected (reference): 9 runs of about 6-8 minutes on 2 cores, about 1.2 hours in all
with the build of large3; the report is docs/reports/sensor_count/report.md.
"""

import ml_collections

from data_prep import sensors as sensors_lib
from cttp_jax.configs import loader

THREE = sensors_lib.SIMULATED
MODELS = (("bubble_gelslim", ("bubble", "gelslim"), ""),
          ("all_three", THREE, ""),
          ("digit_bridge", THREE, "bubble-digit,gelslim-digit"))
# preset -> (synthetic_touch config built without --data-dir, training config,
#            three-sensor passes over the train split per run).
PRESETS = {"tiny": ("tiny3", "tiny", 0.5), "demo": ("demo3", "demo", 10.0),
           "reference": ("large3", "reference", 10.0)}


def get_config(arg=None):
  name = loader.parse_arg(arg, preset="reference").preset
  if name not in PRESETS:
    raise loader.ConfigError(f"Unknown preset {name!r}; the sensor-count study has "
                             f"{', '.join(PRESETS)}")
  dataset, train_config, epochs = PRESETS[name]
  c = ml_collections.ConfigDict()
  c.preset, c.dataset, c.train_config = name, dataset, train_config
  # Passes over train that a three-sensor model makes; a model of S sensors gets
  # 3/S of them, so that each model encodes the same number of images.
  c.epochs = epochs
  c.budget_sensors = len(THREE)
  c.seeds = (42,) if name == "tiny" else (42, 43, 44)
  c.models = MODELS
  # The paper's pair (Bubble <-> GelSlim) and every pair of the model's sensors.
  c.evals = ("linear_probe", "retrieval", "alignment", "sensor_pairs")
  return c
