"""cttp_jax: Contrastive Touch-to-Touch Pretraining in JAX/Flax.

Importing it changes nothing in the process. The console commands set the
XLA CPU flags and the allocator at start (cttp_jax/runtime.py); a script or
notebook that wants the same calls `runtime.set_xla_defaults()` before JAX
starts.
"""
