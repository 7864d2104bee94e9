r"""The identity study (experiments/identity/run.py, `cttp-identity`), one preset per argument.

  cttp-data build synthetic --config large --data-dir DATA
  cttp-identity --preset reference --data-dir DATA/synthetic_touch/large/2.0.0 --workdir runs/identity
  cttp-identity --preset tiny --workdir /tmp/identity_tiny          # seconds per run (tests)

Label-free levers against CTTP's shortcut (the contact geometry both sensors show
solves its loss; the tool's pattern is suppressed: docs/reports/identity/report.md). Each
variant is (name, batch, schedule, fields) as in the negatives ablation: config
fields set on `train_config` at that batch and seed; schedule 'examples' is
`epochs` passes over train. Every lever is off in cttp_jax/configs/paper.py.

Settings are chosen on validation data only (evaluation/evaluators/base.py
VALIDATION_SPLITS: unseen_grasps_val, and the two halves of unseen_tools_val's
grasps for unseen tools): the screen trains every variant at `screen_seeds`; a
lever whose across-sensor accuracy on unseen grasps moves by more than twice its
standard error from `baseline` is confirmed at `seeds` (other seeds than the
screen's), and so is the baseline; `combined` (the fields of every confirmed lever
that raised it, together) then runs at `seeds`. Stage `final` reads the test splits,
once: the baseline and the best confirmed variant at `final_seeds`, seeds no choice
was made with. The data side runs `axis_variants` on each of `data_axes`
(data_prep/simulator/presets.py), on validation data too.
Expected (reference, 2-core AMD EPYC, 2026-12-18): 16 screen runs of 4-8 min each
alone on the cores (about twice that when two share them), then 2 more seeds per
confirmed lever; the data side 2 runs per dataset (`xlarge` 4 times as long); the
report is docs/reports/identity/report.md.
"""

from cttp_jax.configs import common as config_defaults
from experiments import presets

# Pose-conditioned negatives (cttp_jax/configs/common.py says how they are grouped).
POSE_GROUPED = config_defaults.POSE_GROUPED_SAMPLER
AUTHORS_SAMPLER = config_defaults.AUTHORS_SAMPLER
# InfoMin-style independent views: up to 10% of the side, 15 degrees, 10% of scale.
VIEWS = {"shift": 0.1, "rotate_deg": 15.0, "scale": 0.1}


def variants(batch: int) -> tuple:
  return (
      # The authors' setting, their batching too: six loaders (finger x a third of the
      # grasps) run in turn (cttp_jax/data/samplers.py).
      ("authors", batch, "examples", (("data.sampler", AUTHORS_SAMPLER),)),
      ("pose_grouped", batch, "examples", (("data.sampler", POSE_GROUPED),)),
      ("view_augment", batch, "examples", (("data.view_augment", VIEWS),)),
      ("hard_negatives", batch, "examples", (("loss.hard_negative_beta", 1.0),
                                             ("loss.debias_tau_plus", 0.1))),
      ("ifm", batch, "examples", (("loss.ifm_epsilon", 0.1), ("loss.ifm_alpha", 1.0))),
      ("temperature_0.05", batch, "examples", (("loss.temperature", 0.05),)),
      ("temperature_0.1", batch, "examples", (("loss.temperature", 0.1),)),
      ("temperature_0.2", batch, "examples", (("loss.temperature", 0.2),)),
      ("one_finger", batch, "examples", (("data.sampler", dict(config_defaults.SAMPLER_DEFAULTS,
                                                           name="one_finger")),)),
      # Levers that may need each other: views that disagree on the fine pose (each
      # grasp's own tilt and offset, which both sensors show and pose bins cannot
      # group), batches that share the coarse pose, and a temperature low enough
      # that such hard negatives carry the gradient.
      ("grouped_t0.1", batch, "examples", (("data.sampler", POSE_GROUPED), ("loss.temperature", 0.1))),
      ("grouped_t0.05", batch, "examples", (("data.sampler", POSE_GROUPED), ("loss.temperature", 0.05))),
      # The grouped batches' in-group negatives weighted up further by a kernel on
      # pose (CCL-K): theta 2 degrees and y, z 1.5 mm wide, every negative keeping 0.25.
      ("grouped_kernel_t0.1", batch, "examples", (("data.sampler", POSE_GROUPED),
                                                  ("loss.temperature", 0.1),
                                                  ("loss.pose_kernel_deg", 2.0),
                                                  ("loss.pose_kernel_mm", 1.5))),
      # The Bubble branch is the weak one (B->B far below G->G): an encoder of its own
      # per sensor (not the authors' shared ResNet) so depth need not share filters
      # with the GelSlim's colour.
      ("grouped_t0.1_own_encoders", batch, "examples", (("data.sampler", POSE_GROUPED),
                                                        ("loss.temperature", 0.1),
                                                        ("model.share_encoder", False))),
      # One encoder whose transfer needs no per-sensor statistics: one set of BatchNorm
      # statistics over both sensors' batch, in training and at evaluation (joint), or a
      # normalisation with none (GroupNorm with weight-standardised convolutions).
      ("grouped_t0.1_joint_bn", batch, "examples", (("data.sampler", POSE_GROUPED),
                                                    ("loss.temperature", 0.1),
                                                    ("model.bn_mode", "joint"),
                                                    ("model.bn_running", "shared"))),
      ("grouped_t0.1_groupnorm", batch, "examples", (("data.sampler", POSE_GROUPED),
                                                     ("loss.temperature", 0.1),
                                                     ("model.encoder.norm", "group"))),
      ("views_t0.05", batch, "examples", (("data.view_augment", VIEWS), ("loss.temperature", 0.05))),
      ("views_grouped_t0.05", batch, "examples", (("data.view_augment", VIEWS),
                                                  ("data.sampler", POSE_GROUPED),
                                                  ("loss.temperature", 0.05))),
  )


# The variants screened at the real data's number of grasps (`xlarge`, about 20 minutes a
# run here): the authors' setting, the two best of the reference screen
# (docs/reports/identity/report.md), and the best with one set of BatchNorm statistics or none.
XLARGE_VARIANTS = ("authors", "grouped_t0.1", "grouped_t0.05", "grouped_t0.1_joint_bn",
                   "grouped_t0.1_groupnorm")


def get_config(arg=None):
  c = presets.preset_config(arg)
  if c.preset == "paper":
    raise presets.loader.ConfigError("the identity study has presets reference, xlarge, demo "
                                     "and tiny")
  c.batch = 16 if c.preset == "tiny" else 128
  c.small = c.batch  # The 'steps' schedule's reference batch (unused by these variants).
  c.epochs = 1.0 if c.preset == "tiny" else 10.0
  # Seeds: the screen's, the confirmation's (others) and the final figures' (fresh).
  c.screen_seeds = (42,)
  c.seeds = (43,) if c.preset == "tiny" else (43, 44, 48)
  c.final_seeds = (44,) if c.preset == "tiny" else (45, 46, 47)
  c.baseline = "authors"
  c.variants = tuple(v for v in variants(c.batch)
                     if c.preset != "xlarge" or v[0] in XLARGE_VARIANTS)
  # Beside the run's own BatchNorm statistics (per sensor), the probe under one shared
  # set (evaluation/bn_stats.py), as the authors' single encoder has.
  c.bn_modes = ("shared",)
  c.other_mode_evals = ("linear_probe",)
  # Tool accuracy within / across with every direction, retrieval, alignment, what the
  # nearest other-sensor frame shares (partners), and in-hand pose within / across.
  c.evals = ("linear_probe", "retrieval", "alignment", "partners", "pose")
  c.seeds_together = False
  # The data side (stage 'axes'): the baseline and the best lever (docs/reports/identity/report.md)
  # at screen_seeds on simulator sensitivity presets, cheapest first.
  c.axis_variants = ("authors", "grouped_t0.1")
  # Seeds on the sensitivity datasets (the reference data's runs stay the screen's);
  # --axis-seeds 42,43,44 confirms a data-side result.
  c.axis_seeds = c.screen_seeds
  c.data_axes = {"tiny": ("tiny_relief2",), "xlarge": ()}.get(
      c.preset, ("large_relief0.5", "large_relief2", "large_pose0.5", "xlarge"))
  return c
