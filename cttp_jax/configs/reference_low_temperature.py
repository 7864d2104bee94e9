r"""Reference with a low NT-Xent temperature (0.1): the identity study's best single lever
that keeps cross-sensor pose.

  cttp-data build synthetic --config large --data-dir data_large
  cttp-train --config cttp_jax/configs/reference_low_temperature.py \
      --data-dir data_large/synthetic_touch/large/2.0.0 --workdir runs/ref_t01
  cttp-eval --workdir runs/ref_t01

Everything is `reference.py`'s (its arguments too: batch_size, seed, num_examples,
image_size, width, epochs, learning_rate) but the temperature, 0.1 instead of the
authors' 0.5. Why: at 0.5 the loss saturates once the two sensors agree on the edge's
pose (positive cosine 0.98, negatives near 0: little gradient is left for the tool's
pattern); a lower temperature weighs the hard negatives, other tools at a near pose.
Tool-blind: random batches, and pretraining reads no label at all.
Expected (docs/reports/identity_temperature/report.md, `large`, batch 128, 10 epochs: 370
steps here, 377 in the study, which counts 10 x 4,836 pairs; about 6 minutes on 2 cores),
3 seeds: a linear probe on h classifies the tool on unseen grasps at 41.6 +- 5.7 % within
a sensor and 31.8 +- 5.6 % across (`reference.py` at 0.5: 33.6 / 18.9; +12.9 points
across, standard error 3.7: raised), with the cross-sensor pose (theta within 5 degrees)
90.7 % against 91.4 %. Far from the paper's 93 / 85, and below pose-grouped negatives at
the same temperature (reference_pose_grouped.py: 38.4 % across at 3 seeds), which cost
more pose. The one-seed screen (docs/reports/identity/report.md: 38.4 / 28.3) is
superseded by these three seeds.
"""

from cttp_jax.configs import reference


def get_config(arg=None):
  c = reference.get_config(arg)
  c.loss.temperature = 0.1
  return c
