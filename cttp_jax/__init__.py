"""cttp_jax: Contrastive Touch-to-Touch Pretraining in JAX/Flax.

Where things live:

  losses.py      the contrastive losses (NT-Xent, InfoNCE, sigmoid, ...) and the supervised one
  models/        the encoders and heads (ResNet, the CTTP model, T3, MAE, export)
  data/          reading a built dataset: the grain pipeline, preprocessing, batch samplers
  configs/       the presets (tiny, demo, paper, reference, T3) and the config loader
  training/      the trainers: the step, the loop, seeds together, T3 (training/__init__.py)
  rundir/        a run directory: checkpoints, config.json, metrics, lock, provenance
                 (rundir/__init__.py)
  inference.py   a trained run's encoder, from its checkpoint, for embedding
  evaluation/    the evaluators and the reports of a trained run
  cli/           the console commands (cttp-train, cttp-eval, ...; pyproject.toml)
  runtime.py     the process settings a console command applies at start (XLA flags, allocator)
  timing.py      named phase durations: where a long job's time goes

Importing it changes nothing in the process. The console commands set the
XLA CPU flags and the allocator at start (cttp_jax/runtime.py); a script or
notebook that wants the same calls `runtime.set_xla_defaults()` before JAX
starts.
"""
