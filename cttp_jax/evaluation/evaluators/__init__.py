"""One module per evaluator; cttp_jax/evaluation/registry.py runs those named in config.evals.

Each module has the interface described in `base.py`.
"""
