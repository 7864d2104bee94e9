r"""CTTP against the paper's baselines (experiments/baselines/run.py), one preset per argument.

  cttp-baselines --preset demo --workdir runs/baselines      # this file's get_config("demo")
  cttp-baselines --preset paper --data-dir DATA --workdir runs/baselines_paper \
      --imagenet-weights converted/resnet50_torchvision        # GPU

CTTP trains `train_config` at its own length with each of `seeds`; the T3 baselines are
the T3 config `t3` (an argument of cttp_jax/configs/t3.py, which holds the
steps and batch of each size), pretrained in each mode.
Expected (demo): the figures of docs/reports/baselines/report.md (three seeds per method, each method
under its own and one other BatchNorm-statistics mode); see that page for the measured
time on a 2-core CPU.
"""

from experiments import presets


def get_config(arg=None):
  c = presets.preset_config(arg)
  c.seeds = (42,) if c.preset == "tiny" else (42, 43, 44)
  # The argument of cttp_jax/configs/t3.py; tiny T3 sees the tiny dataset's 16 px.
  c.t3 = {"demo": "size=demo", "tiny": "size=tiny,image_size=16", "paper": "size=paper",
          "reference": "size=demo"}[c.preset]
  # BatchNorm statistics beside each method's own (evaluation/bn_stats.py): CTTP keeps
  # per-sensor statistics and is also shown with shared ones; the ResNet baselines have
  # one set and are also shown recalibrated per sensor, which CTTP's per-sensor set is akin to.
  c.cttp_bn_modes = ("shared",)
  c.baseline_bn_modes = ("recalibrated",)
  return c
