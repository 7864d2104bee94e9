r"""Reference with pose-grouped negatives at temperature 0.1: the identity study's best
label-free setting across sensors.

  cttp-data build synthetic --config large --data-dir data_large
  cttp-train --config cttp_jax/configs/reference_pose_grouped.py \
      --data-dir data_large/synthetic_touch/large/2.0.0 --workdir runs/ref_grouped
  cttp-eval --workdir runs/ref_grouped

Everything is `reference.py`'s (its arguments too) but two fields:
  * config.data.sampler: batches filled with groups of up to 8 pairs *touched at the
    same pose* (configs/common.POSE_GROUPED_SAMPLER; a quarter of the dataset's pairs
    left out of the grouping, in separate random batches), so the edge's pose cannot
    tell a group apart and the tool's pattern must (conditional negatives, Tsai et al.
    2021); on the simulator's grid a pose bin holds at most one pair per tool, so a
    group is of different tools;
  * config.loss.temperature 0.1 instead of the authors' 0.5: at 0.5 the grouped
    negatives carry little gradient (the screen: pose-grouped at 0.5 did nothing).
Tool-blind: the sampler reads the pairs' finger, pose (theta, y, z: the real Touch2Touch
data carries them too) and grasp id, never the tool (cttp_jax/data/samplers.py LABELS;
tests/cttp_jax/data/test_samplers.py pretrains with every tool label removed). The figures below were
made with the earlier sampler, which also read the tool label; on the simulator's grid
of poses its batches are bit-identical to this one's (tests/cttp_jax/data/test_samplers.py
test_tool_blind_grouping_equals_the_tool_reading_one_on_grid_poses).
Expected (docs/reports/identity/report.md, `large`, batch 128, 10 epochs; 370 steps here, 377 in
the study, which counts 10 x 4,836 pairs; 4-8 minutes on 2 cores), 3 seeds: a linear
probe on h classifies the tool on unseen grasps at 47.9 +- 7.1 % within a sensor and
38.4 +- 6.8 % across (the authors' settings: 33.6 / 18.9; +19.5 points across,
standard error 4.4: raised); cross-sensor pose (theta within 5 degrees) 85.8 % against
91.4 %, and retrieval R@1 33 % against 45 %: the price of ignoring the pose. The issue's
targets (60 % across, 80 % within) are not reached: the training pairs are memorised
(NT-Xent 1.0 on train against 2.9 held out).

At batch 32 its mean across-sensor figure passes the 60 % target at this scale, though
not beyond doubt (docs/reports/sweep_grouped/report.md, 3 seeds; 10 epochs: 1,510 steps
here, 1,511 in the sweep; 9.7 min of training per run on 2 cores shared with another
run):

  cttp-train --config cttp_jax/configs/reference_pose_grouped.py:batch_size=32 \
      --data-dir data_large/synthetic_touch/large/2.0.0 --workdir runs/ref_grouped_bs32

Expected on unseen grasps, with each sensor's own BatchNorm statistics: 69.2 +- 12.1 %
across (95 % interval of the mean 55.3-83.1; seeds 42-44: 57.2, 81.4, 69.0, one below
60) and 77.1 +- 7.3 % within; with shared statistics only 21.4 % across. Cross-sensor
pose (theta within 5 degrees) 81.9 % (the batch-32 runs' pose evaluation, whose command
the report gives; not in its results JSON); the learning curves are still rising after
the 10 epochs. It is the batch, not the steps: one 40-epoch run at batch 128 (1,511
steps, seed 42) gives 38.7 % across (the report's command; not in a committed results
file).

At the real data's number of grasps it works (docs/reports/identity_scale/report.md, 3 seeds;
about 16 min of training per run on 2 cores):

  cttp-data build synthetic --config xlarge --data-dir data_xlarge
  cttp-train --config cttp_jax/configs/reference_pose_grouped.py \
      --data-dir data_xlarge/synthetic_touch/xlarge/2.0.0 --workdir runs/xlarge_grouped
  cttp-eval --workdir runs/xlarge_grouped

Expected on unseen grasps: 90.4 +- 3.4 % across sensors and 94.6 +- 2.2 % within
(the authors' settings on the same data: 26.0 / 47.0), cross-sensor pose 97.1 %
(authors 98.0), retrieval R@1 86 %, NT-Xent 0.43 on train against 0.59 held out.
On seeds no choice was made with (45-47, test) the same gives 83.5 +- 6.6 / 92.7 +- 3.9
(docs/reports/sweep_xlarge/report.md).

The headline setting: the same ten epochs at batch 32 (6,046 steps; about 19 min of
steps per run on 2 cores), chosen on seeds 45-47's validation curves and measured on
fresh seeds 49-51 (docs/reports/sweep_xlarge_confirm/report.md):

  cttp-train --config cttp_jax/configs/reference_pose_grouped.py:batch_size=32 \
      --data-dir data_xlarge/synthetic_touch/xlarge/2.0.0 --workdir runs/xlarge_grouped_bs32
  cttp-eval --workdir runs/xlarge_grouped_bs32

Expected on unseen grasps: 97.0 +- 0.8 % across and 99.3 +- 0.3 % within with each
sensor's own BatchNorm statistics (the run's own, kept in training), 32.2 +- 1.5 %
across with one shared set (cttp-eval's `shared` rows, made by default); unseen tools
across 54.0 +- 12.0 %. At batch 128's 1,511 steps batch 32 is no better than batch 128
and batch 256 is level with it (88.4 +- 3.9 across; docs/reports/ablation_xlarge): what
batch 32 buys under fixed epochs is the steps.
"""

import ml_collections

from cttp_jax.configs import common
from cttp_jax.configs import reference


def get_config(arg=None):
  c = reference.get_config(arg)
  c.data.sampler = ml_collections.ConfigDict(dict(common.POSE_GROUPED_SAMPLER))
  c.loss.temperature = 0.1
  return c
