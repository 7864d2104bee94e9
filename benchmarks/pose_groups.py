r"""How many same-pose negatives the pose-grouped sampler gives an anchor.

  python benchmarks/pose_groups.py                     # large, batches 32-256, seeds 42-44
  python benchmarks/pose_groups.py --preset xlarge --batch-sizes 128

Builds no data: the train split's labels (finger, pose) are those a build of the
simulator preset writes (the split recipe of data_prep/splits.py over the preset's
grasps, each grasp's commanded pose from data_prep/simulator/simulate.py, both
fingers), and the epochs are cttp_jax/data/samplers.py's own `epoch_order` with the
identity study's sampler (configs/common.POSE_GROUPED_SAMPLER). For each batch size it
prints, over `--epochs` epochs of each seed: the mean size of the groups the sampler
deals, and per anchor (a train pair in a batch) the number of its same-pose negatives,
2 x (the other pairs of its pose bin in its batch: both sensors' frames of each); an
anchor in a full group of 8 has 14. `mix` pairs (ordinary random batches) count too.
"""

from __future__ import annotations

import argparse

import numpy as np

from cttp_jax.configs import common
from cttp_jax.data import samplers
from data_prep import pose as pose_lib
from data_prep import splits
from data_prep.simulator import presets, simulate, tools


def train_labels(preset: str) -> dict[str, np.ndarray]:
  """The train split's finger and pose labels, as a build of `preset` stores them."""
  sim = presets.get_preset(preset)
  grasps = range(sim.num_grasps)
  train = splits.assign_splits({t: grasps for t in tools.TOOL_NAMES}, tools.SEEN_TOOLS,
                               tools.UNSEEN_TOOLS)["train"]
  fingers, poses = [], []
  for _, grasp in train:
    raw = pose_lib.raw_from_inhand_pose(**simulate.commanded_pose(sim, grasp))
    pose = pose_lib.inhand_pose_from_raw(raw["theta"], raw["x"], raw["y"])
    for finger in range(2):
      fingers.append(finger)
      poses.append([np.float32(pose[k]) for k in pose_lib.POSE_FIELDS])
  return {"finger": np.asarray(fingers), "pose": np.asarray(poses, np.float32),
          "grasp_id": np.zeros(len(fingers), np.int64)}


def same_pose_negatives(labels, batch_size: int, sampler, seed: int, epoch: int
                        ) -> np.ndarray:
  """Per anchor of one epoch: 2 x the other pairs of its pose bin in its batch; and
  the size of every same-pose set of two or more pairs in a batch."""
  bins = samplers.pose_bins(labels, sampler)
  order = samplers.epoch_order(labels, batch_size, sampler, seed, epoch)
  out, sizes = [], []
  for batch in order.reshape(-1, batch_size):
    counts = np.bincount(bins[batch])
    out.append(2 * (counts[bins[batch]] - 1))
    sizes.append(counts[counts >= 2])
  return np.concatenate(out), np.concatenate(sizes)


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--preset", default="large")
  parser.add_argument("--batch-sizes", default="32,64,128,256")
  parser.add_argument("--seeds", default="42,43,44")
  parser.add_argument("--epochs", type=int, default=10)
  args = parser.parse_args(argv)
  labels = train_labels(args.preset)
  sampler = samplers.SamplerConfig(**common.POSE_GROUPED_SAMPLER)
  bins = samplers.pose_bins(labels, sampler)
  print(f"{args.preset}: {len(bins)} train pairs in {bins.max() + 1} pose bins "
        f"(at most {np.bincount(bins).max()} pairs a bin); sampler {common.POSE_GROUPED_SAMPLER}")
  print("| batch | same-pose negatives per anchor: mean | 14 (a full group of 8) | 0 | "
        "mean over anchors with any | same-pose sets in a batch: mean size | sizes 5-7 |")
  print("|---|---|---|---|---|---|---|")
  for batch_size in (int(b) for b in args.batch_sizes.split(",")):
    runs = [same_pose_negatives(labels, batch_size, sampler, int(s), e)
            for s in args.seeds.split(",") for e in range(args.epochs)]
    found = np.concatenate([r[0] for r in runs])
    sizes = np.concatenate([r[1] for r in runs])
    print(f"| {batch_size} | {found.mean():.2f} | {100 * (found == 14).mean():.1f} % | "
          f"{100 * (found == 0).mean():.1f} % | {found[found > 0].mean():.2f} | "
          f"{sizes.mean():.2f} | {100 * ((sizes >= 5) & (sizes <= 7)).mean():.0f} % |")


if __name__ == "__main__":
  main()
