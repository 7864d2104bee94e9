r"""Reference with pose-grouped negatives at temperature 0.1 and one encoder per sensor:
the identity study's best label-free setting across sensors.

  cttp-data build synthetic --config large --data-dir data_large
  cttp-train --config cttp_jax/configs/reference_pose_grouped_own_encoders.py \
      --data-dir data_large/synthetic_touch/large/2.0.0 --workdir runs/ref_own
  cttp-eval --workdir runs/ref_own

Everything is `reference_pose_grouped.py`'s (pose-grouped batches, temperature 0.1;
its arguments too) but one field:
  * config.model.share_encoder False: the Bubble and the GelSlim each get their own
    ResNet instead of the authors' shared one, so the depth imprint need not share
    its filters with the GelSlim's colour (the Bubble branch was the weak one).
Tool-blind: the sampler reads the pairs' finger, pose (theta, y, z: the real Touch2Touch
data carries them too) and grasp id, never the tool (cttp_jax/data/samplers.py LABELS;
tests/cttp_jax/data/test_samplers.py pretrains with every tool label removed). The figures below were
made with the earlier sampler, which also read the tool label; on the simulator's grid
of poses its batches are bit-identical to this one's (tests/cttp_jax/data/test_samplers.py
test_tool_blind_grouping_equals_the_tool_reading_one_on_grid_poses).
Expected (docs/reports/identity/report.md, `large`, batch 128, 10 epochs; 370 steps here, 377 in
the study, which counts 10 x 4,836 pairs; 4-8 minutes alone on 2 cores), 3 seeds: a
linear probe on h classifies the tool on unseen grasps at 53.4 +- 4.0 % within a sensor
and 41.7 +- 6.5 % across (the authors' settings: 33.6 / 18.9; +22.9 points across,
standard error 4.2: raised), on unseen tools 48.7 % across (29.6); the Bubble's own
probe B->B 42.8 % (21.0). The price: cross-sensor pose (theta within 5 degrees) 76.1 %
against 91.4 % and retrieval R@1 37 % against 45 %. The issue's targets (60 % across,
80 % within) are not reached on this data: the training pairs are memorised (NT-Xent
1.1 on train against 2.9 held out).
"""

from cttp_jax.configs import reference_pose_grouped


def get_config(arg=None):
  c = reference_pose_grouped.get_config(arg)
  c.model.share_encoder = False
  return c
