"""Config files of the experiments: `sweep.py` and `baselines.py`, each `get_config(preset)`."""
