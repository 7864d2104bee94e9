"""The sensor-count study: its driver (run.py), presets (config.py) and report (report.py)."""
