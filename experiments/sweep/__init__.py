"""The batch-size sweep: its driver (run.py), presets (config.py) and report (report.py)."""
