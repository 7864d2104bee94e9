"""The scaling study: its driver (run.py), presets (config.py)."""
