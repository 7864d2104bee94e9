"""How close the simulator's frames are to the real ones (docs/simulator.md).

  python -m data_prep.validation.sim_vs_real render --out /tmp/new     # our frames, drawn as theirs
  python -m data_prep.validation.sim_vs_real compare --sim new=/tmp/new --json out.json

`frame_measures` holds the measures `sim_vs_real` compares (the edge, the bars, the
shared structure). What each sensor carries about the tool trains a CNN, so it lives
with the studies: `python -m experiments.sensor_diagnostics.run --data-dir DATA`.
"""
