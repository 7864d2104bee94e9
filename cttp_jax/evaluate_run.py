"""The quick end-of-training check: does each sensor retrieve its partner?"""

from __future__ import annotations

from typing import Any

import ml_collections
import numpy as np

from cttp_jax import inference
from cttp_jax.data import dataset as dataset_lib
from cttp_jax.data import pipeline
from cttp_jax.evaluation import metrics


def embed_split(encoder: inference.TrainedEncoder, ds: dataset_lib.PairedDataset, split: str,
                image_size: int, batch_size: int) -> dict[str, dict[str, np.ndarray]]:
  """Both sensors' (h, z) and labels for a whole split, rows paired."""
  arrays = {k: [] for k in ("bubble", "gelslim", "tool", "finger", "pose", "grasp_id")}
  for batch, valid in pipeline.eval_batches(ds, split, image_size, batch_size):
    for k in arrays:
      arrays[k].append(batch[k][:valid])
  arrays = {k: np.concatenate(v) for k, v in arrays.items()}
  labels = {k: arrays[k] for k in ("tool", "finger", "pose", "grasp_id")}
  out = {}
  for sensor in ("bubble", "gelslim"):
    h, z = encoder.embed(arrays[sensor], sensor, batch_size)
    out[sensor] = {"h": h, "z": z, **labels}
  return out


def final_retrieval(config: ml_collections.ConfigDict, workdir: str) -> dict[str, Any]:
  """Cross-sensor retrieval on config.eval.retrieval_split, on h and on z."""
  encoder = inference.load_run(workdir)
  ds = dataset_lib.open_dataset(config.data.dir)
  feats = embed_split(encoder, ds, config.eval.retrieval_split, config.data.image_size,
                      config.eval.batch_size)
  out = {"split": config.eval.retrieval_split, "step": encoder.step}
  for key in ("h", "z"):
    result = metrics.cross_sensor_retrieval(feats["bubble"][key], feats["gelslim"][key],
                                            gallery_size=config.eval.gallery_size)
    result["chance_R@1"] = 1.0 / result["gallery_size"]
    out[key] = result
  return out
