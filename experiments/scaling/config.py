r"""The scaling study (experiments/scaling/run.py), one preset per argument.

  cttp-scaling --preset cpu --workdir runs/scaling     # docs/reports/scaling/report.md, about 1 h on 2 cores
  cttp-scaling --preset tiny --workdir /tmp/scaling    # seconds per run (tests)

`variants`: (name, synthetic_touch dataset config, training config with its
arguments). Each changes one axis of the reference run (cttp_jax/configs/reference.py
at batch 128: the `large` dataset, 32 px, width 16, 10 epochs, lr 3e-4); the
`supervised_*` rows are the upper bounds of cttp_jax/configs/supervised.py on the
same data and model, and `raw_pixels` a linear probe on the flattened frames (the
floor; "raw_pixels:<config>" takes that config's image size and evaluator settings). Every run logs learning curves on validation grasps
(config.train_evals) and is then evaluated with `evals`.
Expected (cpu): the table and curves of docs/reports/scaling/report.md.
"""

from cttp_jax.configs import loader

_CPU = (
    ("reference", "large", "reference"),
    ("epochs_20", "large", "reference:epochs=20"),
    ("demo_data", "demo", "reference:epochs=40"),  # The same pairs seen, from 1/4 of the grasps.
    ("lr_1e-3", "large", "reference:learning_rate=0.001"),
    ("size_48", "large", "reference:image_size=48"),
    ("supervised_bubble", "large", "supervised:sensors=bubble"),
    ("supervised_gelslim", "large", "supervised:sensors=gelslim"),
    ("supervised_both", "large", "supervised:sensors=both"),
    ("raw_pixels", "large", "raw_pixels:reference"),
)
_TINY = (
    ("reference", "tiny", "tiny"),
    ("supervised_both", "tiny", "supervised:base=tiny"),
    ("raw_pixels", "tiny", "raw_pixels:tiny"),
)


def get_config(arg=None):
  preset = loader.parse_arg(arg, preset="cpu").preset
  variants = {"cpu": _CPU, "tiny": _TINY}
  if preset not in variants:
    raise loader.ConfigError(f"Unknown preset {preset!r}; choose one of {', '.join(variants)}")
  c = loader.parse_arg(None, preset=preset)
  c.variants = variants[preset]
  # Per run after training: the probe's and kNN's tool accuracy, retrieval, alignment.
  c.evals = ("linear_probe", "knn", "retrieval", "alignment", "partners")
  # The evaluators of the learning curves (config.train_evals.names of every run).
  c.curve_evals = ("knn", "retrieval", "alignment")
  # Converged: the mean of the last quarter of a curve's points is within twice
  # its standard error of the quarter before.
  c.curve_metrics = ("unseen_grasps/knn_within", "unseen_grasps/knn_across",
                     "unseen_grasps/retrieval_R@1", "unseen_grasps/mixing_z")
  return c
