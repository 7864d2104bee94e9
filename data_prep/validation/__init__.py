"""How close the simulator's frames are to the real ones (docs/simulator.md).

  python -m data_prep.validation.sim_vs_real --real REAL_DIR --sim SIM_DIR   # frame measures, side by side
  python -m data_prep.validation.sensor_diagnostics --data-dir DATA          # what each sensor carries

`frame_measures` holds the measures both use (the edge, the bars, the shared structure).
"""
