r"""Reference with pose-grouped negatives at temperature 0.1 and one set of BatchNorm
statistics for both sensors: one encoder that carries the tool across sensors.

  cttp-data build synthetic --config xlarge --data-dir data_xlarge
  cttp-train --config cttp_jax/configs/reference_pose_grouped_joint_bn.py \
      --data-dir data_xlarge/synthetic_touch/xlarge/2.0.0 --workdir runs/xlarge_joint_bn
  cttp-eval --workdir runs/xlarge_joint_bn --heldout val   # the figures below: validation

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
Expected (docs/reports/identity_xlarge/report.md; `xlarge`, batch 128, 10 epochs: 1,510
steps here, 1,511 in the study, which counts 10 x 19,350 pairs; about 22 min of training
and 4 of evaluation on 2 cores; validation data, one seed, 42: a screen, not a result;
the test figures at fresh seeds come from the identity study's final stage, not yet run): a linear probe on h names the tool on unseen grasps
at 89.2 % within a sensor and 82.5 % across (one set of statistics; the per-sensor-trained
setting with one shared set: 84.3 / 31.3), on unseen tools 62.4 % across (53.4 with
per-sensor statistics, 32.8 shared; chance 33.3); cross-sensor pose 91.6 % of theta
errors within 5 degrees (97.8 per-sensor).
"""

from cttp_jax.configs import reference_pose_grouped


def get_config(arg=None):
  c = reference_pose_grouped.get_config(arg)
  c.model.bn_mode = "joint"
  c.model.bn_running = "shared"
  return c
