"""A run directory: what training leaves on disk, and the rules for touching it.

  checkpointing.py   orbax checkpoints (state, grain iterator, config), damage, resume
  config_io.py       the run's config.json, and the config as a plain dict for comparing
  metrics_writer.py  metrics.jsonl and TensorBoard events
  run_record.py      provenance.json: the code that trained the run; stale runs set aside
  provenance.py      the code's identity (source hash, git) and the machine's, for reports
  workdir_lock.py    the exclusive lock, so two runs never share a directory
  io_util.py         atomic file writes: no reader ever sees half a file

Layout of a run: checkpoints/, config.json, metrics.jsonl, tensorboard/,
provenance.json, preprocessing.json, .lock (docs/training.md). Nothing here
imports the trainers or the evaluation (tests/cttp_jax/test_import_graph.py).
"""
