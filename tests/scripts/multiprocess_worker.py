"""One JAX process of a CPU multi-process training run (started by
tests/cttp_jax/training/test_cttp_slow.py).

  python multiprocess_worker.py PROCESS_ID NUM_PROCESSES PORT DATA_DIR WORKDIR

With NUM_PROCESSES > 1 it calls jax.distributed.initialize on localhost with
gloo CPU collectives; every process reads its shard of each global batch.
Process 0 writes the final parameters to WORKDIR/final_params.npz.
"""

import sys

import jax
import numpy as np


def main(process_id: int, num_processes: int, port: int, data_dir: str, workdir: str):
  if num_processes > 1:
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=f"localhost:{port}",
                               num_processes=num_processes, process_id=process_id)
  from cttp_jax.configs import tiny  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import cttp  # pylint: disable=g-import-not-at-top
  config = tiny.get_config()
  config.data.dir = data_dir
  config.train.num_examples = 2 * config.train.global_batch_size  # Two steps.
  config.train.checkpoint_every_steps = 2
  summary = cttp.train(config, workdir)
  if process_id == 0:
    # The state is replicated: every process holds a full local copy.
    params = summary["state"].params
    flat = {jax.tree_util.keystr(k): np.asarray(v.addressable_data(0))
            for k, v in jax.tree_util.tree_flatten_with_path(params)[0]}
    np.savez(f"{workdir}/final_params.npz", loss=summary["final_loss"], **flat)


if __name__ == "__main__":
  main(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5])
