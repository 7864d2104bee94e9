r"""The one encoder of `reference_pose_grouped_joint_bn.py`, pretrained on more tools:
the train split's nine tools plus nine that only pretraining sees (the `*_tools`
datasets' split extra_tools_train; data_prep/simulator/tools.py EXTRA_TOOLS), for as
many pairs as the nine-tool run sees. The one-encoder issue's tool-diversity lever, for
tools pretraining never saw.

  cttp-data build synthetic --config xlarge_tools --data-dir data_xlarge_tools
  cttp-train --config cttp_jax/configs/reference_pose_grouped_joint_bn_tools.py \
      --data-dir data_xlarge_tools/synthetic_touch/xlarge_tools/2.0.0 \
      --workdir runs/xlarge_joint_bn_tools
  cttp-eval --workdir runs/xlarge_joint_bn_tools --heldout val

Everything is `reference_pose_grouped_joint_bn.py`'s (its arguments too) but:
  * config.data.train_split "train+extra_tools_train": batches are drawn from both
    splits (still tool-blind: the sampler groups by pose); the probes, the kNN and every
    other evaluator read the train split alone, so their classes are the nine tools';
  * the run's length: num_examples defaults to 193,500 pairs (ten passes over `xlarge`'s
    19,350 train pairs: 1,511 steps at batch 128), the pairs the nine-tool run sees,
    so that only the variety of tools changes; num_examples=N or epochs=E (passes over
    both splits) override it.
The `xlarge_tools` dataset's twelve tools render and split exactly as `xlarge`'s (the
same validation and test frames; tests/data_prep/test_extra_tools.py checks it at tiny
scale), so the figures stand beside the nine-tool run's.
Expected (simulated `xlarge_tools`, seed 42, validation, one set of statistics; the
run was killed once and resumed, so it gives no timing): 91.0 % within / 77.3 % across on unseen
grasps, 91.2 / 63.2 on unseen tools; the nine-tool run at the same seed 89.2 / 82.5 and
89.4 / 62.4 (docs/reports/transfer_diagnostics_tools/report.md). 193,500 pairs are 4.4
passes over the two splits' 43,542, against ten over train alone.
"""

from typing import Any, Mapping

from cttp_jax.configs import common
from cttp_jax.configs import reference_pose_grouped_joint_bn

EXTRA_TOOLS_SPLIT = "train+extra_tools_train"
# Ten passes over `xlarge`'s 19,350 train pairs: the nine-tool run's pairs.
NINE_TOOL_PAIRS = 193_500


def _given(arg: str | Mapping[str, Any] | None) -> set[str]:
  """The argument names `arg` sets (the command line's "a=1,b=2" or a mapping)."""
  if isinstance(arg, Mapping):
    return set(arg)
  return {item.partition("=")[0].strip() for item in (arg or "").split(",") if item.strip()}


def get_config(arg=None):
  c = reference_pose_grouped_joint_bn.get_config(arg)
  c.data.train_split = EXTRA_TOOLS_SPLIT
  if not _given(arg) & {"epochs", "num_examples"}:
    c = common.train_on_examples(c, NINE_TOOL_PAIRS)
  return c
