r"""Reference3: the reference CTTP (docs/reports/scaling/report.md) on three sensors.

  cttp-data build synthetic --config large3 --data-dir data_large3
  cttp-train --config cttp_jax/configs/reference3.py --data-dir data_large3 --workdir runs/ref3

Arguments as cttp_jax/configs/reference.py (batch_size 128, seed 42,
num_examples, image_size 32, width 16, epochs 10, learning_rate 3e-4). Every
pair of the Soft Bubble, the GelSlim and the simulated DIGIT is aligned.
Expected: 10 epochs at batch 128 on large3's 4,836 train pairs, about 6
minutes on 2 cores (3/2 of reference.py's step); the sensor-count study
(cttp-sensors, docs/reports/sensor_count/report.md) runs this config's model.
"""

from cttp_jax.configs import common
from cttp_jax.configs import reference


def get_config(arg=None):
  return common.three_sensors(reference.get_config(arg))
