"""CTTP against the paper's baselines: its driver (run.py), presets (config.py)."""
