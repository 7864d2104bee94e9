r"""The identity study: which label-free lever makes CTTP carry the tool across sensors?

  cttp-identity --preset reference --data-dir DATA/synthetic_touch/large/2.0.0 --workdir runs/identity
  cttp-identity --preset xlarge --data-dir DATA/synthetic_touch/xlarge/2.0.0 --workdir runs/id_xl
  cttp-identity --preset tiny --workdir /tmp/identity_tiny       # seconds per run (tests)

Each variant of the preset (experiments/identity/config.py) switches on one lever:
pose-conditioned negatives, independent views per sensor, hard-negative or IFM
losses, a lower temperature, one-finger batches; the baseline is the authors'
setting with their batching. Training and evaluation are the negatives ablation's
(`common.run_variant`: resumable, stale runs retrained); this file adds
the screen's logic and the report. Every choice is made on validation data
(unseen_grasps_val; unseen_tools_val's two halves of grasps: base.VALIDATION_SPLITS);
the test splits are read by stage `final` alone. Stages, in one resumable call:

  screen   every variant at `screen_seeds` (validation);
  confirm  the baseline and each variant whose across-sensor accuracy on unseen
           grasps moved by more than twice its standard error, at `seeds`, which
           differ from the screen's (validation);
  combine  the fields of every confirmed lever that raised it, together, at `seeds`;
  final    the best variant of the last stage run (--final names another), then the
           baseline, at `final_seeds`, fresh seeds, on the test splits: the figures to
           quote (--straight-to-final: from the screen, confirm and combine not run);
  axes     the data side: `axis_variants` (the baseline and the best lever) at
           `axis_seeds` (default: the screen's) on each simulator sensitivity preset of `data_axes`
           (data_prep/simulator/presets.py: more grasps, taller or lower relief,
           less diverse poses), each built into WORKDIR/axes/<preset>/data (validation).

Every run is evaluated under its own (per-sensor) BatchNorm statistics and, for the
probe, under one shared set (`shared/...` figures). WORKDIR then holds
identity_results.json, identity_report.md (per stage and variant: within / across on
unseen grasps and tools with intervals in both BatchNorm modes, the four directions,
retrieval, the nearest-neighbour shares, cross-sensor pose, the final training and
held-out contrastive losses; a verdict per lever; the data side's table) and
identity_across.png (identity_axes.png for the data side). --stage names the last
stage to run.
"""

from __future__ import annotations

import os
import time
from typing import Any, Mapping, Sequence

import numpy as np

from cttp_jax import losses
from cttp_jax.rundir import metrics_writer
from cttp_jax.evaluation import evaluate
from cttp_jax.evaluation import features as features_lib
from cttp_jax.evaluation import plots
from data_prep import sensors as sensors_lib
from experiments import claims
from experiments import common
from experiments import reports

DIRECTIONS = common.PAPER_DIRECTIONS
# Each sensor's probe on itself (B->B, G->G): which branch is the weak one.
WITHIN = tuple(sensors_lib.direction_labels(sensors_lib.TOUCH2TOUCH)["within"])
STAGES = ("screen", "confirm", "combine", "final", "axes")
# Where each stage's figures come from (evaluation/evaluators/base.py HELDOUT).
STAGE_HELDOUT = {"screen": "val", "confirm": "val", "combine": "val", "final": "test",
                 "axes": "val"}
RAISED, LOWERED, NOT_DETECTED = "raised", "lowered", claims.NOT_DETECTED


def heldout_loss(run_dir: str, temperature: float, batch: int, split: str,
                 heldout: str = "test") -> float | None:
  """Plain NT-Xent (losses.multi_sensor_nt_xent) of the run's cached z on `split` (of
  its `heldout` evaluation), at the run's temperature, averaged over random batches of
  `batch` (seed 0): the same measure on train and held-out grasps, whatever loss the
  run trained with."""
  cache = os.path.join(run_dir, common.EVAL_DIRS[heldout], "features")
  try:
    feats, _ = features_lib.load_cached(cache, split)
  except (FileNotFoundError, OSError, ValueError):
    return None
  sensors = [s for s in sensors_lib.TOUCH2TOUCH if s in feats]
  z = np.stack([feats[s]["z"] for s in sensors], axis=1)
  batch = min(batch, len(z))
  order = np.random.default_rng(0).permutation(len(z))
  values = [float(losses.multi_sensor_nt_xent(z[order[i:i + batch]], temperature))
            for i in range(0, len(z) - batch + 1, batch)]
  return float(np.mean(values)) if values else None


def run_figures(run_dir: str, results: Mapping[str, Any], config, heldout: str = "test"
                ) -> dict[str, float]:
  """The figures the report needs beyond registry.summarise: the probe's four
  directions, cross-sensor pose (share of |theta error| <= 5 degrees), the losses
  (held-out: the unseen-grasps split of `heldout`)."""
  out: dict[str, float] = {}
  probe = results.get("classification", {})
  for setting in ("unseen_grasps", "unseen_tools"):
    for d in DIRECTIONS:
      if setting in probe and d in probe[setting]:
        out[f"{setting}/{d}"] = 100 * probe[setting][d]["accuracy"]
  pose = results.get("pose", {})
  for setting in ("unseen_grasps", "unseen_tools"):
    for kind in ("within", "across"):
      if setting in pose and kind in pose[setting]:
        out[f"{setting}/pose_theta5_{kind}"] = 100 * pose[setting][kind]["theta_within_5"]
  metrics = metrics_writer.read_metrics(run_dir)
  if metrics:
    out["final_train_loss"] = float(metrics[-1]["loss"])
  batch = config.train.global_batch_size
  held = {"test": "unseen_grasps_test", "val": "unseen_grasps_val"}[heldout]
  for name, split in (("train_loss_eval", "train"), ("heldout_loss", held)):
    value = heldout_loss(run_dir, config.loss.temperature, batch, split, heldout)
    if value is not None:
      out[name] = value
  return out


def lever_effect(summaries, name: str, baseline: str, key: str = "unseen_grasps/across"
                 ) -> dict[str, Any]:
  """`name` against the baseline on `key`: difference, standard error (seed spread and
  bootstrap, claims.contrast) and the verdict (twice the standard error)."""
  difference, se = claims.contrast([reports.contrast_group(summaries[name], key)],
                                   [reports.contrast_group(summaries[baseline], key)])
  verdict = {1: RAISED, -1: LOWERED, 0: NOT_DETECTED}[claims.detected(difference, se)]
  return {"difference": difference, "standard_error": se, "verdict": verdict,
          "seeds": len(summaries[name])}


def combined_variant(study, confirmed: Sequence[str]):
  """The variant with the fields of every confirmed lever together (a later one wins
  a shared field, such as two temperatures: main() lists them by rising effect), or
  None with fewer than two, or when one of them already is that combination."""
  if len(confirmed) < 2:
    return None
  by_name = {v[0]: v for v in study.variants}
  fields = {}
  for name in confirmed:
    fields.update(dict(by_name[name][3]))
  if any(dict(by_name[name][3]) == fields for name in confirmed):
    return None
  return ("combined", study.batch, "examples", tuple(fields.items()))


def _train(study, variant, seeds, ds, workdir, summaries, run_dirs, heldout: str = "val"):
  """Trains and evaluates `variant` at `seeds` into workdir/runs on `heldout` data; sets
  its figures in `summaries` and its run dirs in `run_dirs` (one stage's), under its name."""
  found, dirs, _ = common.run_variant("cttp-identity", study, variant, seeds, ds, workdir,
                                      None, heldout=heldout)
  num_train = ds.num_examples("train")
  for summary, seed, run_dir in zip(found, seeds, dirs):
    config = common.variant_config(study, variant, seed, ds.directory, num_train)
    results = next(iter(evaluate.load_results(
        os.path.join(run_dir, common.EVAL_DIRS[heldout])).values()))
    summary.update(run_figures(run_dir, results, config, heldout))
    if results.get("bn_stats") in ("shared", "none"):  # Its own figures are one set's (or none's).
      summary.update({f"shared/{k}": v for k, v in list(summary.items())
                      if k.startswith(("unseen_grasps/", "unseen_tools/"))
                      and f"shared/{k}" not in summary})
  summaries[variant[0]], run_dirs[variant[0]] = found, dirs


def _parse_args(argv):
  parser = common.make_parser("cttp-identity", __doc__, ("reference", "xlarge", "demo", "tiny"))
  parser.set_defaults(preset="reference")
  parser.add_argument("--stage", choices=STAGES, default="axes",
                      help="the last stage to run (default: all five)")
  parser.add_argument("--only", help="comma-separated variants to screen (default: all)")
  parser.add_argument("--confirm", help="comma-separated levers to confirm (default: every lever "
                      "the screen found moving); the report lists the others as unconfirmed")
  parser.add_argument("--final", help="the variant of stage final (default: the best of the "
                      "last stage before it, on validation)")
  parser.add_argument("--straight-to-final", action="store_true",
                      help="from the screen straight to stage final: confirm and combine are "
                      "not run (when the cores allow only the final's runs); the report says so")
  parser.add_argument("--data-axes", help="comma-separated sensitivity datasets for the data "
                      "side (default: the preset's data_axes); the report covers these")
  parser.add_argument("--axis-seeds", help="comma-separated seeds for the data side's "
                      "sensitivity datasets (default: the preset's axis_seeds)")
  args = parser.parse_args(argv)
  study = common.load_preset("identity", args.preset, "cttp-identity")
  study.reuse_stale = args.reuse_stale
  if args.axis_seeds:
    try:
      study.axis_seeds = tuple(int(s) for s in args.axis_seeds.split(","))
    except ValueError:
      parser.error(f"--axis-seeds: {args.axis_seeds!r} is not comma-separated integers")
  if args.data_axes:
    unknown = [a for a in args.data_axes.split(",") if a not in study.data_axes]
    if unknown:
      parser.error(f"--data-axes: {', '.join(unknown)} not among {', '.join(study.data_axes)}")
    study.data_axes = tuple(args.data_axes.split(","))
  names = [v[0] for v in study.variants] + ["combined"]
  if args.final and args.final not in names:
    parser.error(f"--final: {args.final!r} is not a variant; they are {', '.join(names)}")
  if args.straight_to_final and STAGES.index(args.stage) < STAGES.index("final"):
    parser.error(f"--straight-to-final: needs --stage final or axes, not {args.stage!r}")
  return args, study


def stages_to_run(last: str, straight_to_final: bool = False) -> list[str]:
  """The stages up to `last`, in order; without confirm and combine when going
  straight from the screen to the final stage."""
  skipped = ("confirm", "combine") if straight_to_final else ()
  return [s for s in STAGES[:STAGES.index(last) + 1] if s not in skipped]


def best_variant(effects: Mapping[str, Mapping[str, Any]], summaries, baseline: str) -> str:
  """The variant with the highest mean across-sensor accuracy on unseen grasps among
  those raised by their stage's verdict (the baseline when none was)."""
  raised = [n for n, e in effects.items() if e["verdict"] == RAISED]
  mean = lambda n: float(np.mean([r["unseen_grasps/across"] for r in summaries[n]]))
  return max(raised, key=mean) if raised else baseline


def main(argv=None) -> None:
  """cttp-identity, in order: the flags and preset; the dataset; the stages up to --stage
  (module docstring): screen every variant, confirm those that moved, combine the raised
  levers, the final figures of the best on the test splits, the data side on each
  sensitivity dataset; the across-sensor plot; identity_results.json, then
  identity_report.md (with the data side's section and plots when stage axes ran)."""
  args, study = _parse_args(argv)
  to_run = stages_to_run(args.stage, args.straight_to_final)
  reached = lambda stage: stage in to_run
  variants = [v for v in study.variants
              if v[0] == study.baseline or not args.only or v[0] in args.only.split(",")]
  start, started, workdir, ds = common.open_study(args.workdir, args.data_dir, study.dataset)
  stages = {s: {} for s in STAGES}  # stage -> {variant: [figures per seed]}
  run_dirs = {s: {} for s in STAGES}  # stage -> {variant: [run dir per seed]}
  for variant in variants:  # The screen.
    _train(study, variant, study.screen_seeds, ds, workdir, stages["screen"], run_dirs["screen"])
    s = stages["screen"][variant[0]][0]
    print(f"[identity] screen {variant[0]}: across (unseen grasps, validation) "
          f"{s['unseen_grasps/across']:.1f}, within {s['unseen_grasps/within']:.1f} "
          f"({time.perf_counter() - start:.0f} s)", flush=True)
  screen = {n: lever_effect(stages["screen"], n, study.baseline) for n in stages["screen"]
            if n != study.baseline}
  moved = [n for n, e in screen.items() if e["verdict"] != NOT_DETECTED]
  confirm, combined = {}, None
  chosen = [n for n in moved if not args.confirm or n in args.confirm.split(",")]
  if reached("confirm") and chosen:
    for variant in [v for v in variants if v[0] in chosen or v[0] == study.baseline]:
      _train(study, variant, study.seeds, ds, workdir, stages["confirm"], run_dirs["confirm"])
    confirm = {n: lever_effect(stages["confirm"], n, study.baseline) for n in chosen}
  effects, chosen_from = (confirm, "confirm") if confirm else (screen, "screen")
  # The strongest lever last, so its value wins a shared field.
  raised = sorted((n for n, e in effects.items() if e["verdict"] == RAISED),
                  key=lambda n: effects[n]["difference"])
  if reached("combine"):
    combined = combined_variant(study, raised)
    if combined:
      _train(study, combined, study.seeds, ds, workdir, stages["confirm"], run_dirs["confirm"])
      confirm["combined"] = lever_effect(stages["confirm"], "combined", study.baseline)
      effects, chosen_from = confirm, "confirm"
  final, best = {}, args.final or best_variant(effects, stages[chosen_from], study.baseline)
  if reached("final"):
    by_name = {v[0]: v for v in study.variants + ((combined,) if combined else ())}
    for name in dict.fromkeys((best, study.baseline)):  # The figure to quote first.
      _train(study, by_name[name], study.final_seeds, ds, workdir, stages["final"],
             run_dirs["final"], heldout="test")
    for found in (stages["final"], run_dirs["final"]):  # Reported baseline first.
      for name in [n for n in found if n != study.baseline]:
        found[name] = found.pop(name)
    if best != study.baseline:
      final = {best: lever_effect(stages["final"], best, study.baseline)}
  axes = {}
  if reached("axes"):
    by_name = {v[0]: v for v in study.variants}
    for name in [n for n in study.axis_variants if n not in stages["screen"]]:  # Left out by --only.
      _train(study, by_name[name], study.screen_seeds, ds, workdir, stages["screen"], run_dirs["screen"])
    screened = {n: stages["screen"][n] for n in study.axis_variants}
    axes = data_axes(study, by_name, screened, ds, workdir, run_dirs["axes"])
  figure = plot_across({f"{stage}: {n}": runs for stage, found in stages.items()
                        for n, runs in found.items()}, os.path.join(workdir, "identity_across.png"))
  head = common.report_provenance(run_dirs, started, ds)
  meta = {"preset": study.preset, "dataset": ds.record(), "train_config": study.train_config,
          "batch": study.batch, "epochs": study.epochs, "baseline": study.baseline,
          "screen_seeds": list(study.screen_seeds), "seeds": list(study.seeds),
          "final_seeds": list(study.final_seeds), "final_variant": best if final else None,
          "variants": {v[0]: [v[1], v[2], [list(f) for f in v[3]]] for v in
                       variants + ([combined] if combined else [])},
          "unconfirmed": [n for n in moved if n not in confirm] if confirm else [],
          "stages_run": to_run, "straight_to_final": args.straight_to_final,
          "runs": run_dirs}

  def report() -> str:  # Made once the results are written; the data side's plots too.
    text = markdown_report(stages, {"screen": screen, "confirm": confirm, "final": final},
                           meta, head, figure)
    if axes:
      curves = reports.plot_learning_curves(
          {**{f"reference/{n}": run_dirs["screen"][n] for n in study.axis_variants},
           **run_dirs["axes"]},
          os.path.join(workdir, "identity_axes_curves.png"), batch_size=study.batch,
          title="Identity, the data side: learning curves")
      text += axes_report(axes, study,
                          plot_axes(axes, os.path.join(workdir, "identity_axes.png")), curves)
    return text

  common.write_results(workdir, "identity", "identity", start, {
      "provenance": head, "meta": meta, "per_run": stages, "screen": screen,
      "confirm": confirm, "final": final, "axes": axes}, report)


def data_axes(study, by_name, reference, ds, workdir: str, run_dirs) -> dict[str, Any]:
  """Stage 'axes': study.axis_variants at study.axis_seeds on each sensitivity
  dataset (validation data), their run dirs set in `run_dirs` as '<preset>/<variant>'.
  `reference` holds those variants' screen runs on the study's own dataset `ds`.
  Returns {dataset: {"dataset", "train_pairs", "per_run", "lever", "data"}}: the lever's effect on that data, and the data's effect on each variant
  (against the same variant on `ds`), both as lever_effect gives them."""
  baseline, lever = study.axis_variants
  record = ds.record()
  out = {record["config"] or "reference": {
      "dataset": record, "train_pairs": ds.num_examples("train"), "per_run": reference,
      "lever": lever_effect(reference, lever, baseline), "data": {}}}
  for preset in study.data_axes:
    axis_dir = os.path.join(workdir, "axes", preset)
    axis_ds = common.ensure_dataset(None, axis_dir, preset)
    summaries, dirs = {}, {}
    for name in study.axis_variants:
      _train(study, by_name[name], study.axis_seeds, axis_ds, axis_dir, summaries, dirs)
      run_dirs[f"{preset}/{name}"] = dirs[name]
      for s in summaries[name]:
        print(f"[identity] axis {preset} {name} seed {s['seed']}: across (unseen grasps) "
              f"{s['unseen_grasps/across']:.1f}, within {s['unseen_grasps/within']:.1f}", flush=True)
    out[preset] = {
        "dataset": axis_ds.record(), "train_pairs": axis_ds.num_examples("train"),
        "per_run": summaries, "lever": lever_effect(summaries, lever, baseline),
        "data": {n: lever_effect({"axis": summaries[n], "reference": reference[n]}, "axis",
                                 "reference") for n in study.axis_variants}}
  return out


def plot_axes(axes, path: str) -> str:
  """Each variant's accuracies on each dataset of the data side."""
  series = {f"{preset}: {n}": runs for preset, a in axes.items() for n, runs in a["per_run"].items()}
  return plots.grouped_accuracy_bars(reports.aggregate(series), path,
                                     "Identity, the data side: linear probe on h")


def axes_report(axes, study, figure: str, curves: str | None = None) -> str:
  """The data side's section of the report."""
  baseline, lever = study.axis_variants
  lines = ["## The data side: under which data conditions does CTTP carry the tool?", "",
           f"`{baseline}` and `{lever}` at seed(s) {', '.join(map(str, study.axis_seeds))} on "
           f"simulator presets (the reference data's runs: seed(s) "
           f"{', '.join(map(str, study.screen_seeds))}) that each change one thing of the "
           "reference data (data_prep/simulator/presets.py); the default simulator is not "
           "retuned. Unseen grasps, linear probe on h, %: one seed, [its 95% bootstrap interval "
           "over test grasps]; more, mean ± standard deviation [95% interval of the mean]. "
           "'Data effect': the variant on this data against itself on the reference data.", "",
           "| data | train pairs | variant | within | across | " + " | ".join(WITHIN)
           + " | R@1 | pose theta<=5 across | NT-Xent train | NT-Xent held-out | "
           "data effect (across) |",
           "|" + "---|" * 12]
  for preset, a in axes.items():
    for n in a["per_run"]:
      effect = a["data"].get(n)
      cells = [_cell(a["per_run"], n, k, f) for k, f in (
          ("unseen_grasps/within", "{:.1f}"), ("unseen_grasps/across", "{:.1f}"),
          *((f"unseen_grasps/{d}", "{:.1f}") for d in WITHIN),
          ("unseen_grasps/retrieval_R@1", "{:.1f}"), ("unseen_grasps/pose_theta5_across", "{:.1f}"),
          ("train_loss_eval", "{:.2f}"), ("heldout_loss", "{:.2f}"))]
      effect_text = (f"{effect['difference']:+.1f} (s.e. {effect['standard_error']:.1f}): "
                     f"{effect['verdict']}" if effect else "reference")
      lines.append(f"| {preset} | {a['train_pairs']} | {n} | " + " | ".join(cells)
                   + f" | {effect_text} |")
  lines += ["", f"![the data side]({os.path.basename(figure)})", ""]
  if curves:  # Whether each run had converged: k-NN tool accuracy on validation grasps.
    lines += ["Learning curves (k-NN tool accuracy within and across sensors, retrieval and "
              "mixing on validation grasps while training; "
              "per sensitivity dataset and variant):", "",
              f"![learning curves of the data side]({os.path.basename(curves)})", ""]
  lines += [f"**`{lever}` against `{baseline}` (across, unseen grasps) on each dataset:**"]
  for preset, a in axes.items():
    e = a["lever"]
    lines.append(f"- {preset}: {e['difference']:+.1f} points (standard error "
                 f"{e['standard_error']:.1f}, {e['seeds']} seed(s)): **{e['verdict']}**.")
  return "\n".join(lines + [""]) + "\n"


def plot_across(summaries, path: str) -> str:
  """Across-sensor accuracy on unseen grasps per variant (mean over seeds, bars: the
  95% interval of the mean), beside within."""
  agg = reports.aggregate(summaries)
  return plots.grouped_accuracy_bars(agg, path, "Identity levers: linear probe on h")


def _cell(summaries, name, key, fmt="{:.1f}"):
  return reports.cell_text(summaries, name, key, fmt) if key in summaries[name][0] else "-"


STAGE_TITLES = {
    "screen": "Screen (validation data, seeds {screen_seeds})",
    "confirm": "Confirmation (validation data, seeds {seeds})",
    "final": "Final figures (test splits, read once; fresh seeds {final_seeds})"}


def _stage_tables(name: str, summaries, meta) -> list[str]:
  """One stage's tables: accuracy in both BatchNorm modes, then mechanism and losses."""
  names = list(summaries)
  shared = any("shared/unseen_grasps/across" in r for n in names for r in summaries[n])
  seeds = {k: ", ".join(map(str, meta[k])) for k in ("screen_seeds", "seeds", "final_seeds")}
  held = "unseen_grasps_test" if name == "final" else "unseen_grasps_val"
  lines = [f"## {STAGE_TITLES[name].format(**seeds)}", "",
           "Tool accuracy, linear probe on h, % (chance: 11.1 on unseen grasps, 33.3 on unseen "
           "tools). Unprefixed columns: each run's own BatchNorm statistics (per sensor, as kept "
           "in training, unless the variant keeps one set or has none); `shared`: one set for "
           "both sensors (the authors' single encoder), or, for a normalisation without running "
           "statistics (GroupNorm), its own figures.", "",
           "| variant | seeds | grasps within | grasps across | tools within | tools across | "
           + " | ".join(DIRECTIONS) + " |"
           + (" shared: grasps within | shared: grasps across | shared: tools across |"
              if shared else ""),
           "|" + "---|" * (13 if shared else 10)]
  keys = ["unseen_grasps/within", "unseen_grasps/across", "unseen_tools/within",
          "unseen_tools/across", *(f"unseen_grasps/{d}" for d in DIRECTIONS)]
  if shared:
    keys += ["shared/unseen_grasps/within", "shared/unseen_grasps/across",
             "shared/unseen_tools/across"]
  for n in names:
    lines.append(f"| {n} | {len(summaries[n])} | " + " | ".join(_cell(summaries, n, k) for k in keys)
                 + " |")
  lines += ["", f"Mechanism, pose and losses (unseen grasps, per-sensor statistics): nearest "
            "other-sensor neighbour the same tool, or another tool at a near pose (%); pose: "
            "share of cross-sensor theta errors within 5 degrees; losses: the last logged "
            "training loss (the variant's own loss), and plain NT-Xent of the evaluated z on "
            f"train and on held-out grasps ({held}), at the run's temperature.", "",
            "| variant | R@1 | NN same tool | NN other tool, near pose | pose theta<=5 across | "
            "final train loss | NT-Xent train | NT-Xent held-out |", "|" + "---|" * 8]
  for n in names:
    lines.append(f"| {n} | " + " | ".join(_cell(summaries, n, k, f) for k, f in (
        ("unseen_grasps/retrieval_R@1", "{:.1f}"), ("partners/same_tool", "{:.1f}"),
        ("partners/near_pose_other_tool", "{:.1f}"), ("unseen_grasps/pose_theta5_across", "{:.1f}"),
        ("final_train_loss", "{:.3f}"), ("train_loss_eval", "{:.3f}"),
        ("heldout_loss", "{:.3f}"))) + " |")
  return lines + [""]


def markdown_report(stages, verdicts, meta, head, figure: str) -> str:
  """The report: per stage run, its tables; the verdicts; where the best stands."""
  lines = ["# Identity, not geometry: label-free levers for CTTP across sensors", "",
           common.provenance_markdown(head), "",
           f"Preset {meta['preset']}: training config `{meta['train_config']}`, batch "
           f"{meta['batch']}, {meta['epochs']:g} epochs, baseline `{meta['baseline']}` (the "
           "authors' settings and batching). Settings are chosen on validation data "
           "(unseen_grasps_val; for unseen tools, probes trained on one half of "
           "unseen_tools_val's grasps and tested on the other); only the final stage reads the "
           "test splits. Each cell: mean ± standard deviation over seeds [95% interval of the "
           "mean, seed spread and a bootstrap over held-out grasps]; one seed: the bootstrap's "
           "interval alone.", ""]
  for name in ("screen", "confirm", "final"):
    if stages.get(name):
      lines += _stage_tables(name, stages[name], meta)
  lines += [f"![across-sensor accuracy per lever]({os.path.basename(figure)})", "",
            "## Verdicts (across-sensor accuracy, unseen grasps, per-sensor statistics, "
            "against the baseline)", ""]
  for stage, title in (("screen", "Screen (validation)"), ("confirm", "Confirmation (validation)"),
                       ("final", "Final (test)")):
    if not verdicts.get(stage):
      continue
    lines.append(f"**{title}:**")
    for n, e in verdicts[stage].items():
      lines.append(f"- {n}: {e['difference']:+.1f} points (standard error "
                   f"{e['standard_error']:.1f}, {e['seeds']} seed(s)): **{e['verdict']}**.")
    lines.append("")
  not_run = [s for s in ("confirm", "combine", "final") if s not in meta["stages_run"]]
  if meta.get("straight_to_final"):
    lines += ["Straight from the screen to the final stage (--straight-to-final): the final "
              "variant is --final's or the screen's best (validation, its seeds alone); "
              "confirm and combine were not run.", ""]
  elif not_run:
    lines += [f"Stages not run in this invocation (--stage {meta['stages_run'][-1]}): "
              f"{', '.join(not_run)}.", ""]
  last = next(s for s in ("final", "confirm", "screen") if stages.get(s))
  lines += standing(stages[last], meta["baseline"], last)
  if meta.get("unconfirmed"):
    lines += [f"Moved in the screen but not confirmed at {len(meta['seeds'])} seeds "
              f"(left out with --confirm): {', '.join(meta['unconfirmed'])}; their verdicts "
              "rest on one seed.", ""]
  return "\n".join(lines) + "\n"


TARGET_ACROSS = 60.0  # The target on unseen grasps; the supervised ceiling is 85.


def standing(summaries, baseline: str, stage: str = "final") -> list[str]:
  """Where the best variant of `stage` stands against the target, and what the figures
  say holds it back: memorised pairs (held-out NT-Xent far above train) and the
  weaker branch."""
  mean = lambda n, k: float(np.mean([r[k] for r in summaries[n]])) if k in summaries[n][0] else None
  best = max(summaries, key=lambda n: mean(n, "unseen_grasps/across"))
  across = mean(best, "unseen_grasps/across")
  data = "test splits" if stage == "final" else "validation data"
  lines = ["## Where it stands", "",
           f"Best across-sensor accuracy on unseen grasps ({stage}, {data}, per-sensor "
           f"statistics): `{best}`, {across:.1f} % "
           f"({len(summaries[best])} seed(s)), against the target of {TARGET_ACROSS:.0f} %: "
           + ("**reached**." if across >= TARGET_ACROSS else
              f"**not reached** ({TARGET_ACROSS - across:.1f} points short).")]
  first, second = (sensors_lib.get(s).short_title for s in sensors_lib.TOUCH2TOUCH)
  for n in dict.fromkeys((baseline, best)):
    train, held = mean(n, "train_loss_eval"), mean(n, "heldout_loss")
    bb, gg = (mean(n, f"unseen_grasps/{d}") for d in WITHIN)
    if None not in (train, held, bb, gg):
      lines.append(f"- `{n}`: NT-Xent {train:.2f} on train pairs against {held:.2f} on held-out "
                   f"grasps (a gap of {held - train:.2f}: "
                   + ("the training pairs are memorised" if held - train > 0.5 else "little memorised")
                   + f"); the {first}'s probe {WITHIN[0]} {bb:.1f} % against the {second}'s "
                   f"{WITHIN[1]} {gg:.1f} %.")
  return lines + [""]


def run() -> None:
  """cttp-identity: the console entry; the runtime first (cttp_jax/runtime.py)."""
  common.console_entry("cttp-identity", main)


if __name__ == "__main__":
  run()
