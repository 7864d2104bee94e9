r"""The batch-size sweep (experiments/batch_size_sweep.py), one preset per argument.

  cttp-sweep --preset demo --workdir runs/sweep       # this file's get_config("demo")
  cttp-sweep --preset tiny --workdir /tmp/sweep_tiny  # seconds per run
  cttp-sweep --preset paper --data-dir DATA --workdir runs/sweep_paper   # GPU

Each run trains `train_config` with arguments
batch_size=<each of batch_sizes>,seed=<each of seeds>,num_examples=<epochs x the
train split>, so every run sees the same pairs whatever its batch size.
Expected (demo): five runs of about a minute each on a 2-core CPU, a report
matching docs/sweep_demo_report.md.
"""

from experiments.configs import common


def get_config(arg=None):
  c = common.preset_config(arg)
  c.batch_sizes = (16, 32) if c.preset == "tiny" else (16, 32, 64, 128, 256)
  c.seeds = (42,)
  # Passes over the train split per run: the authors' 100 epochs for the paper.
  c.epochs = {"demo": 10.0, "tiny": 1.0, "paper": 100.0}[c.preset]
  return c
