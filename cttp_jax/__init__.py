"""cttp_jax: Contrastive Touch-to-Touch Pretraining in JAX/Flax.

Importing the package adds XLA CPU flags that won the train-step benchmark
(docs/performance.md) to XLA_FLAGS, unless CTTP_XLA_DEFAULTS=0 or the flag is
already set. They only take effect if the JAX backend has not started yet
(import cttp_jax before running anything with jax) and only touch the CPU.
"""

import os

# Convolutions through XLA's Eigen runtime instead of YNNPACK: the weight-
# gradient convs run faster, the whole step 1.15-1.5x (docs/performance.md).
CPU_XLA_FLAGS = ("--xla_cpu_experimental_ynn_fusion_type=-individual_convolution",)


def _add_cpu_xla_flags() -> None:
  if os.environ.get("CTTP_XLA_DEFAULTS", "1") == "0":
    return
  flags = os.environ.get("XLA_FLAGS", "")
  for flag in CPU_XLA_FLAGS:
    if flag.split("=", 1)[0] not in flags:
      flags = f"{flags} {flag}".strip()
  os.environ["XLA_FLAGS"] = flags


_add_cpu_xla_flags()
