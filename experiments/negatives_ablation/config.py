r"""The negatives ablation (experiments/negatives_ablation/run.py), one preset per argument.

  cttp-ablation --preset reference --data-dir DATA_LARGE --workdir runs/ablation \
      --reuse-sweep runs/sweep_reference          # the reference sweep's plain runs are reused
  cttp-ablation --preset tiny --workdir /tmp/ablation_tiny                # seconds per run
  cttp-ablation --preset xlarge --data-dir DATA_XLARGE --workdir runs/ablation_xl \
      --reuse-sweep runs/sweep_xl --reuse-stale   # the xlarge sweep's drop (below)

The paper's batch-size experiment changes three things with the batch: the
negatives per positive, the batch BatchNorm normalises over, and the optimiser
steps (its epochs are fixed). Each variant below moves one of them, from the
large batch 2S back to the small batch S (S = `small`, the authors' 128 at
reference scale), and the questions group the variants each comparison needs:

  negatives    2S with the 2S-2 negatives of S (loss.num_negatives) vs plain S, 2S;
  bn_batch     contrastive 2S and 4S at BatchNorm chunk S (GradCache) vs plain;
  steps        2S with the steps of S (so twice the pairs) vs 2S with its own;
  loss         nt_xent vs clip_infonce (no same-sensor negatives) vs sigmoid at S, 2S;
  temperature  0.1, 0.2, 0.5 (the authors'), 1.0 at S and 2S.

A variant: (name, batch, schedule, fields). schedule 'examples' sees `epochs`
passes over train whatever the batch (the paper's); 'steps' takes the steps of
batch S under 'examples'. fields: config fields set on the training config
(`train_config` at that batch and seed). Variants of the first two questions run
every seed of `seeds`, the others `few_seeds`.
Expected (reference): 23 runs besides the 6 reused from the reference sweep, about
2 hours on 2 cores; the report is docs/reports/negatives_ablation/report.md.

xlarge: the causes of the xlarge sweep's drop from 128 to 256 (docs/reports/sweep_xlarge) on
its setting (`reference_pose_grouped`, seeds 45-47, ten epochs), all three seeds for every
question: negatives, bn_batch (2S only: 4S = 512 is past the sweep), steps (the sweep's
fixed-steps run at 256, reused with --reuse-sweep), and the one the `large` ablation left
open (docs/reports/negatives_ablation_grouped), the make-up of the negatives:

  blocks       2S as two pose-grouped batches of S in a row, each anchor contrasted with
               its own S only (data.sampler.batch_block = loss.negative_block = S), so its
               negatives are batch S's in number and share of same-pose pairs, with
               BatchNorm and the steps of 2S; against negatives_{2S-2}_at_{2S} (batch S's
               number, drawn uniformly from 2S: batch 2S's share) it isolates the share.

Nine runs at 256 besides the sweep's (about 25-30 min each on 2 cores).
"""

from experiments import presets

# The sigmoid loss at SigLIP's initialisation: logit scale 10 (t = 0.1), bias -10,
# both learnt (the bias always is; cttp_jax/models/cttp.py).
_SIGMOID = (("loss.name", "sigmoid"), ("loss.temperature", 0.1),
            ("model.learnable_temperature", True), ("loss.init_bias", -10.0))


def variants(s: int) -> tuple:
  """Every variant at small batch s."""
  plain = lambda b: (f"plain_{b}", b, "examples", ())
  out = [plain(s), plain(2 * s), plain(4 * s),
         (f"negatives_{2 * s - 2}_at_{2 * s}", 2 * s, "examples",
          (("loss.num_negatives", 2 * s - 2),)),
         (f"gradcache_{2 * s}_bn_{s}", 2 * s, "examples", (("train.chunk_size", s),)),
         (f"gradcache_{4 * s}_bn_{s}", 4 * s, "examples", (("train.chunk_size", s),)),
         (f"steps_of_{s}_at_{2 * s}", 2 * s, "steps", ())]
  for b in (s, 2 * s):
    out += [(f"clip_infonce_{b}", b, "examples", (("loss.name", "clip_infonce"),)),
            (f"sigmoid_{b}", b, "examples", _SIGMOID)]
    out += [(f"temperature_{t}_{b}", b, "examples", (("loss.temperature", t),))
            for t in (0.1, 0.2, 1.0)]
  return tuple(out)


def blocks(s: int) -> tuple:
  """2S made of two batches of S in a row, each anchor contrasted within its own."""
  return (f"blocks_{s}_at_{2 * s}", 2 * s, "examples",
          (("data.sampler.batch_block", s), ("loss.negative_block", s)))


def xlarge_variants(s: int) -> tuple:
  """The xlarge preset's: the first three questions at 2S, and the blocks."""
  wanted = {f"plain_{s}", f"plain_{2 * s}", f"negatives_{2 * s - 2}_at_{2 * s}",
            f"gradcache_{2 * s}_bn_{s}", f"steps_of_{s}_at_{2 * s}"}
  return tuple(v for v in variants(s) if v[0] in wanted) + (blocks(s),)


def xlarge_questions(s: int) -> tuple:
  """negatives, bn_batch without 4S, steps; and the blocks against uniform subsampling."""
  negatives, bn_batch, steps = questions(s)[:3]
  return (negatives, (*bn_batch[:2], bn_batch[2][:3]), steps,
          ("blocks", "Make-up of the negatives (same-pose share)",
           (f"plain_{s}", f"plain_{2 * s}", f"negatives_{2 * s - 2}_at_{2 * s}", blocks(s)[0])))


def questions(s: int) -> tuple:
  """(question, title, its variants); the first two get every seed."""
  return (
      ("negatives", "Negatives per positive",
       (f"plain_{s}", f"plain_{2 * s}", f"negatives_{2 * s - 2}_at_{2 * s}")),
      ("bn_batch", "BatchNorm batch (GradCache)",
       (f"plain_{s}", f"plain_{2 * s}", f"gradcache_{2 * s}_bn_{s}", f"plain_{4 * s}",
        f"gradcache_{4 * s}_bn_{s}")),
      ("steps", "Same steps or same examples",
       (f"plain_{s}", f"plain_{2 * s}", f"steps_of_{s}_at_{2 * s}")),
      ("loss", "Loss",
       (f"plain_{s}", f"clip_infonce_{s}", f"sigmoid_{s}", f"plain_{2 * s}",
        f"clip_infonce_{2 * s}", f"sigmoid_{2 * s}")),
      ("temperature", "Temperature",
       tuple(f"temperature_{t}_{b}" if t != 0.5 else f"plain_{b}"
             for b in (s, 2 * s) for t in (0.1, 0.2, 0.5, 1.0))),
  )


def get_config(arg=None):
  c = presets.preset_config(arg)
  if c.preset == "paper":
    raise presets.loader.ConfigError("the ablation has presets reference, xlarge, demo and tiny")
  c.small = {"tiny": 16, "demo": 64, "reference": 128, "xlarge": 128}[c.preset]
  c.epochs = {"tiny": 1.0, "demo": 10.0, "reference": 10.0, "xlarge": 10.0}[c.preset]
  c.seeds = (42,) if c.preset == "tiny" else (42, 43, 44)
  c.few_seeds = (42,)
  c.variants = variants(c.small)
  c.questions = questions(c.small)
  if c.preset == "xlarge":  # The sweep's setting and seeds (experiments/sweep/config.py).
    c.train_config = "reference_pose_grouped"
    c.seeds = c.few_seeds = (45, 46, 47)
    c.variants = xlarge_variants(c.small)
    c.questions = xlarge_questions(c.small)
  # After training: the probe's and kNN's tool accuracy, retrieval, alignment (no pose,
  # insertion or t-SNE, which answer none of the questions).
  c.evals = ("linear_probe", "knn", "retrieval", "alignment")
  # Train a variant's seeds as one program (cttp_jax/training/seeds.py; cttp-ablation
  # --seeds-together): the same runs; off, as on this CPU it is 0.31-0.80x (docs/performance.md).
  c.seeds_together = False
  return c
