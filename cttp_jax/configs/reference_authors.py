r"""Reference with the authors' batching: their six loaders (one per finger and per
interleaved third of the grasps) run in turn, each shuffled (cttp_jax/data/samplers.py
"authors"; MMintLab/CTTP training.py). The authors'-setting baseline of the identity
study and of the batch-size sweep's contrast arm.

  cttp-data build synthetic --config xlarge --data-dir data_xlarge
  cttp-train --config cttp_jax/configs/reference_authors.py \
      --data-dir data_xlarge/synthetic_touch/xlarge/2.0.0 --workdir runs/xlarge_authors
  cttp-eval --workdir runs/xlarge_authors

Everything is `reference.py`'s (its arguments too: batch_size, seed, num_examples,
image_size, width, epochs, learning_rate) but config.data.sampler. Tool-blind, as every
sampler. Expected (docs/reports/sweep_xlarge_authors/report.md, `xlarge`, seeds 45-47,
10 epochs: batch 128 1,511 steps, 11-13 minutes of training steps on a
2-core AVX-512 EPYC, 13-18 on the AVX2 one; batch 256 755 steps):
a linear probe on h far below the paper's chart and below the pose-grouped setting
(reference_pose_grouped.py): 26.5 % across and 51.8 % within on unseen grasps at batch 128,
25.7 / 52.7 at 256 (chance 11.1), unseen tools across at chance.
"""

from cttp_jax.configs import common
from cttp_jax.configs import reference
import ml_collections


def get_config(arg=None):
  c = reference.get_config(arg)
  c.data.sampler = ml_collections.ConfigDict(dict(common.AUTHORS_SAMPLER))
  return c
