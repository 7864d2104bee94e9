"""Why the transfer needs per-sensor statistics, and why unseen tools stay near chance: run.py (the diagnostics) and report.py."""
