r"""The batch-size sweep (experiments/sweep/run.py), one preset per argument.

  cttp-sweep --preset main --workdir runs/main        # this file's get_config("main")
  cttp-sweep --preset demo --workdir runs/sweep       # get_config("demo")
  cttp-sweep --preset xlarge --data-dir DATA/synthetic_touch/xlarge/2.0.0 --workdir runs/sweep_xl
  cttp-sweep --preset tiny --workdir /tmp/sweep_tiny  # seconds per run
  cttp-sweep --preset paper --data-dir DATA --workdir runs/sweep_paper   # GPU

Each run trains `train_config` with arguments
batch_size=<each of batch_sizes>,seed=<each of seeds>,num_examples=<epochs x the
train split>: every run is given the same pairs whatever its batch size (it sees
whole batches only, steps x batch, the remainder of the last dropped). Each
run is evaluated with its own BatchNorm statistics (per sensor) and, for the
evaluators `other_mode_evals`, under each mode of `bn_modes` too.
Expected (main): three runs (the best label-free setting at batches 128 and 256, the
authors' setting at 128; seed 42; 64,000 pairs each), about 33 minutes on 2 CPU cores, and
docs/reports/main/report.md's figures (batch 128: 84.0 % within, 70.9 % across on unseen
grasps). Expected (demo): nine runs (batches 32, 128 and 256, three seeds each), about 15
minutes, a report matching docs/reports/sweep_demo/report.md. xlarge: the full study
(batches 128, 256, 32, 64 at seeds 45-47, 10 epochs, plus its arms), hours.
"""

from experiments import presets


def get_config(arg=None):
  c = presets.preset_config(arg)
  # The paper sweeps 16-256; the demo keeps 32, 128 and 256 (the range users ask for)
  # so that three seeds each fit the README's time (batch 16's 753 steps did not, with
  # the bounded-memory allocator: docs/performance.md). xlarge runs its headline batch
  # first, then the paper's drop, then the small batches (the report sorts them).
  c.batch_sizes = {"demo": (32, 128, 256), "tiny": (16, 32), "reference": (16, 128, 256),
                   "paper": (16, 32, 64, 128, 256), "xlarge": (128, 256, 32, 64),
                   "main": (128, 256)}[c.preset]
  # xlarge: seeds no setting was chosen with (the identity study chose on 42-44 and 48).
  c.seeds = {"tiny": (42,), "xlarge": (45, 46, 47), "main": (42,)}.get(c.preset, (42, 43, 44))
  # Further arms of the same sweep, each (name, training config, schedule, batch sizes),
  # run after the main one into WORKDIR/arms/<name> and reported beside it: for xlarge,
  # the best label-free setting (tool-blind, chosen on validation) under the steps of
  # batch 128 too, and the authors' setting with their batching for contrast.
  c.arms = ()
  if c.preset == "xlarge":
    c.train_config = "reference_pose_grouped"
    c.arms = (("steps", "reference_pose_grouped", "steps", (32, 256)),
              ("authors", "reference_authors", "examples", (128, 256)))
  if c.preset == "main":  # The README's main job: the transfer and the paper's drop, quickly.
    c.arms = (("authors", "reference_authors", "examples", (128,)),)
    # 500 steps at batch 128: a run cut there gave 71.2 % across on validation grasps
    # (docs/decisions.md, session 8); a third of the paper's 10 epochs.
    c.num_examples = 64000
  # Passes over the train split per run: the authors' 100 epochs for the paper.
  # Reference: 10 epochs of the large dataset, where CTTP's curves flatten (docs/reports/scaling/report.md).
  c.epochs = {"demo": 10.0, "tiny": 1.0, "reference": 10.0, "paper": 100.0,
              "xlarge": 10.0, "main": 10.0}[c.preset]
  # examples: every run is given epochs x the train split (the paper's fixed epochs); steps:
  # every run takes the steps of `reference_batch` under 'examples' (cttp-sweep --schedule).
  c.schedule = "examples"
  c.reference_batch = 128  # The authors' batch.
  # Learning rate x (batch / reference_batch)^p: none (p = 0, the authors'), sqrt, linear
  # (cttp-sweep --lr-scaling).
  c.lr_scaling = "none"
  # BatchNorm statistics beside the run's own (evaluation/bn_stats.py), for the probe only.
  # Evaluators of the training config the sweep's report does not read: the in-hand
  # pose heads (300 epochs each) were 10% of the demo sweep's time (docs/performance.md).
  # main also skips the offline insertion proxy and kNN (about 32 of some 210 s of each
  # xlarge run's evaluation in the sweep's phase table); its tables show '-' there.
  c.skip_evals = ("pose", "insertion", "knn") if c.preset == "main" else ("pose",)
  c.bn_modes = ("shared",)
  c.other_mode_evals = ("linear_probe", "paper_probe")
  # Train each batch size's seeds as one program (cttp_jax/training/seeds.py; cttp-sweep
  # --seeds-together): the same runs; off, as on this CPU it is 0.31-0.80x (docs/performance.md).
  c.seeds_together = False
  return c
