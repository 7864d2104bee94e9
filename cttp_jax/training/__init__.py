"""Training: CTTP pretraining, seeds of one config trained together, the T3 baseline.

  cttp.py             `train(config, workdir)`: one CTTP run, from the checks to the summary
  seeds.py            `train_seeds(configs, workdirs)`: S seeds of one config as one program
  t3.py               the T3 baseline (MAE, tool classification or pose) on the same loop
  step.py             CTTP's pure step: loss, gradients (GradCache or not), the update
  state.py            the model, optimiser and train state built from a config
  gradcache.py        the exact gradient of a contrastive loss with the encoder run in chunks
  sharding.py         the mesh, the sharded batch and `jit_step`
  nan_guard.py        no NaN/inf reaches parameters or checkpoints; TrainingDiverged
  loop.py             the loop: restore or init, `step_rhythm` (log / checkpoint / signals)
  config_checks.py    a config checked whole before any data is read; the step count
  learning_curves.py  the evals logged during training (config.train_evals)

The loss itself is cttp_jax/losses.py; what a run leaves on disk (checkpoints,
config.json, metrics, the lock, provenance) is cttp_jax/rundir/. The step and
what it is built from never import the loop (tests/cttp_jax/test_import_graph.py).
"""
