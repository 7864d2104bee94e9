"""The identity study: its driver (run.py), presets (config.py)."""
