"""The negatives ablation: its driver (run.py), presets (config.py) and report (report.py)."""
