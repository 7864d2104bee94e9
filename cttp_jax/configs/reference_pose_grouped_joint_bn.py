r"""Reference with pose-grouped negatives at temperature 0.1 and one set of BatchNorm
statistics for both sensors: one encoder that carries the tool across sensors.

  cttp-data build synthetic --config xlarge --data-dir data_xlarge
  cttp-train --config cttp_jax/configs/reference_pose_grouped_joint_bn.py \
      --data-dir data_xlarge/synthetic_touch/xlarge/2.0.0 --workdir runs/xlarge_joint_bn
  cttp-eval --workdir runs/xlarge_joint_bn   # test splits; --heldout val to choose on

Everything is `reference_pose_grouped.py`'s (pose-grouped batches, temperature 0.1,
tool-blind; its arguments too) but two fields:
  * config.model.bn_mode "joint": in training each BatchNorm layer normalises the
    Bubble's and the GelSlim's halves of the batch with one mean and variance, computed
    over both, instead of each sensor's own;
  * config.model.bn_running "shared": one set of running statistics is kept, and the
    evaluation uses it for both sensors, as the authors' single encoder does.
Why: trained with per-sensor statistics, the same setting transfers only through them
(docs/reports/transfer_diagnostics/report.md: with one shared set its across-sensor
accuracy falls from 92 to 31 %, and the gap sits in the early layers' statistics), so a
new sensor needs frames of its own before anything transfers.
Expected (docs/reports/identity_xlarge/report.md, the identity study's final stage;
`xlarge`, batch 128, 10 epochs: 1,510 steps here, 1,511 in the study, which counts
10 x 19,350 pairs; about 22 min of training and 4 of evaluation on 2 cores), at the three
seeds no choice was made with (45, 46, 47; the test splits, read once; mean +- standard
deviation over seeds): a linear probe on h names the tool on unseen grasps at
93.0 +- 0.4 % within a sensor and 86.4 +- 1.6 % across, with one set of statistics (the
per-sensor-trained setting at the same seeds, its statistics kept: 92.7 / 83.5 +- 6.6;
with one shared set: 21.5 across), and on unseen tools 52.9 +- 6.8 % across (chance 33.3;
per-sensor: 41.4). On the screen (validation, seed 42, where it was chosen): 89.2 / 82.5,
unseen tools 62.4 on validation's half-split protocol.
"""

from cttp_jax.configs import reference_pose_grouped


def get_config(arg=None):
  c = reference_pose_grouped.get_config(arg)
  c.model.bn_mode = "joint"
  c.model.bn_running = "shared"
  return c
