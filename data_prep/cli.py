"""cttp-data: simulate paired touches, build TFDS datasets, draw contact sheets.

  cttp-data simulate --config full                # renders grasps, prints pairs/s
  cttp-data build synthetic --config demo --data-dir DIR
  cttp-data build touch2touch --manual-dir RAW --data-dir DIR   # the lab's .pt files
  cttp-data simulate-raw --config full --out RAW  # simulated grasps in the real .pt layout
  cttp-data show --config demo --out sheet.png    # contact sheet PNG
  cttp-data verify DIR                            # reads every record of every shard
  cttp-data publish --data-dir DIR --out RELEASE  # a release: card, checksums, Croissant
  cttp-data verify RELEASE                        # checksums, TFDS and Croissant reads

Errors in the input (a bad name, an unwritable directory, a damaged dataset)
end in one line, `cttp-data: error: ...`; --debug shows their traceback.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time

from tqdm import tqdm


class CliError(SystemExit):
  """Bad command-line input: printed as one clear line, exit status 2."""

  def __init__(self, message: str):
    super().__init__(f"cttp-data: error: {message}")


def _count(count: int, word: str) -> str:
  """'1 tool', '3 tools'."""
  return f"{count} {word}{'' if count == 1 else 's'}"


def positive_int(text: str) -> int:
  try:
    value = int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
  if value <= 0:
    raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
  return value


def _tool_list(text: str | None) -> list[str]:
  from data_prep.simulator import tools as tools_lib  # pylint: disable=g-import-not-at-top
  if not text:
    return list(tools_lib.TOOL_NAMES)
  names = [t.strip() for t in text.split(",") if t.strip()]
  for name in names:
    try:
      tools_lib.get_tool(name)
    except ValueError as e:
      raise CliError(str(e)) from None
  return names


def _sim_config(name: str):
  from data_prep.simulator import presets  # pylint: disable=g-import-not-at-top
  try:
    return presets.get_preset(name)
  except ValueError as e:
    raise CliError(str(e)) from None


def cmd_simulate(args) -> None:
  import cv2  # pylint: disable=g-import-not-at-top
  from data_prep.simulator import simulate  # pylint: disable=g-import-not-at-top
  cv2.setNumThreads(1)  # Report a per-core figure.
  config = _sim_config(args.config)
  tools = _tool_list(args.tools)
  grasps = min(args.grasps or config.num_grasps, config.num_grasps)
  # One pair = one finger of one grasp, both sensors: what the builder renders.
  items = [(t, g, f) for g in range(grasps) for t in tools for f in (0, 1)]
  for tool in tools:  # Warm the per-session caches (references) before timing.
    simulate.render_finger(config, tool, 0, 0)
    simulate.render_finger(config, tool, 0, 1)
  start_wall, start_cpu = time.perf_counter(), time.process_time()
  for tool, grasp, finger in tqdm(items, desc="simulate"):
    simulate.render_finger(config, tool, grasp, finger)
  wall, cpu = time.perf_counter() - start_wall, time.process_time() - start_cpu
  print(f"config={args.config} bubble={config.bubble.grid.shape} "
        f"gelslim={config.gelslim.grid.shape}: {len(items)} pairs in {wall:.2f} s -> "
        f"{len(items) / wall:.0f} pairs/s wall, {len(items) / cpu:.0f} pairs/s per core (CPU time)")


def _print_summary(builder) -> None:
  info = builder.info
  print(f"{'split':<22}{'examples':>10}{'tools':>7}{'grasps':>8}")
  for split in info.splits:
    source = builder.as_data_source(split=split)
    tools, grasps = set(), set()
    for i in range(len(source)):
      # Reading only labels: random access decodes the whole example, so this
      # is a cheap pass only relative to the build itself.
      ex = source[i]
      tools.add(int(ex["tool"]))
      grasps.add((int(ex["tool"]), int(ex["grasp_id"])))
    print(f"{split:<22}{len(source):>10}{len(tools):>7}{len(grasps):>8}")


def _channels(values) -> str:
  """One statistic: a depth sensor's value, or an RGB sensor's per channel."""
  if isinstance(values, (int, float)):
    return f"{values:.5f}"
  return "[" + ", ".join(f"{v:.5f}" for v in values) + "]"


def _prepare(make_builder, **kwargs):
  """make_builder().download_and_prepare(**kwargs); returns the builder. A build prints its
  own first and last lines (data_prep/builders: 'Built NAME (simulated; ...) at PATH'). A
  dataset already there is checked, every record read (data_prep/verify.py): a sound one
  is reused, and said so; a damaged one is built again, and is kept until the new one is
  complete (so a failed rebuild leaves it as it was)."""
  from data_prep import builders  # pylint: disable=g-import-not-at-top
  from data_prep import verify  # pylint: disable=g-import-not-at-top
  builder = make_builder()
  path = os.fspath(builder.data_path)
  if not os.path.isdir(path):
    builder.download_and_prepare(**kwargs)
    return builder
  try:
    problems = verify.check_dataset(path, full=True)
  except ValueError as e:  # Its dataset_info.json is unreadable.
    problems = [str(e)]
  if not problems:
    builder.download_and_prepare(**kwargs)
    print(f"Already built: {builders.dataset_name(builder)} at {path}; reused as it is "
          "(remove that folder to build it again)")
    return builder
  # Beside it, under a name dataset readers skip (incomplete.*), until the new one is done.
  aside = os.path.join(os.path.dirname(path), f"incomplete.damaged.{os.path.basename(path)}")
  if os.path.exists(aside):
    shutil.rmtree(aside)
  print(f"{builders.dataset_name(builder)} at {path} is damaged ({problems[0]}"
        f"{f'; and {len(problems) - 1} more' if len(problems) > 1 else ''}); building it again",
        flush=True)
  os.replace(path, aside)
  try:
    builder = make_builder()  # Afresh: the first one read the damaged dataset's info.
    builder.download_and_prepare(**kwargs)
  except BaseException:
    if not os.path.exists(path):
      os.replace(aside, path)
    raise
  shutil.rmtree(aside)
  return builder


def _finish_build(builder) -> None:
  """Summary of a finished build; the builder has written cttp_stats.json."""
  from data_prep import norm_stats  # pylint: disable=g-import-not-at-top
  from data_prep import sensors as sensors_lib  # pylint: disable=g-import-not-at-top
  _print_summary(builder)
  stats, _ = norm_stats.ensure_stats(builder.data_path)
  if stats:
    sensors = [e["name"] for e in (builder.info.metadata or {}).get("sensors", [])] or list(
        sensors_lib.TOUCH2TOUCH)
    parts = [f"{name} mean {_channels(stats[f'{name}_mean'])} std "
             f"{_channels(stats[f'{name}_std'])}" for name in sensors if f"{name}_mean" in stats]
    print(f"normalisation (train): {'; '.join(parts)}")


def _prepare_data_dir(path: str) -> str:
  path = os.path.abspath(os.path.expanduser(path))
  if os.path.exists(path) and not os.path.isdir(path):
    raise CliError(f"--data-dir {path} exists and is not a directory")
  try:
    os.makedirs(path, exist_ok=True)
  except OSError as e:
    raise CliError(f"--data-dir {path}: cannot create it ({e.strerror})") from None
  if not os.access(path, os.W_OK):
    raise CliError(f"--data-dir {path} is not writable")
  return path


def cmd_build_synthetic(args) -> None:
  _sim_config(args.config)  # Validates the name before anything is written.
  from data_prep.builders.synthetic_touch import synthetic_touch_dataset_builder as b  # pylint: disable=g-import-not-at-top
  data_dir = _prepare_data_dir(args.data_dir)
  # TFDS writes into an `incomplete.*` folder and renames it only on success,
  # so an interrupted build leaves no half-written dataset.
  builder = _prepare(lambda: b.Builder(config=args.config, data_dir=data_dir,
                                       num_workers=args.workers))
  _finish_build(builder)


def _record_spec(resolution: str):
  """Image sizes the touch2touch builder expects: the real sensors', or a
  simulator preset's (for trees written by `simulate-raw --config tiny|demo`)."""
  from data_prep import records  # pylint: disable=g-import-not-at-top
  if resolution in ("real", "full"):
    return records.RecordSpec()
  config = _sim_config(resolution)
  return records.RecordSpec(bubble_shape=config.bubble.grid.shape,
                            gelslim_shape=config.gelslim.grid.shape)


def _require_torch() -> None:
  from data_prep import touch2touch_layout as layout  # pylint: disable=g-import-not-at-top
  try:
    layout.require_torch()
  except ImportError as e:
    raise CliError(str(e)) from None


def _print_raw_summary(tree) -> None:
  from data_prep import touch2touch_layout as layout  # pylint: disable=g-import-not-at-top
  unseen = [t for t in tree.tools if t in layout.UNSEEN_TOOLS]
  print(f"Found {_count(len(tree.tools), 'tool')} in {tree.root} ({len(unseen)} unseen: "
        f"{', '.join(unseen) or 'none'})")
  for group in layout.GROUPS:
    pairs = tree.pairs_in(group)
    if pairs:
      print(f"  {group:<11}{len(pairs):>7} grasp{'s' * (len(pairs) != 1)} in "
            f"{_count(len({p.tool for p in pairs}), 'tool')}")
  if tree.skipped:
    print(f"  {len(tree.skipped)} file(s) cannot be paired and will be skipped")


def cmd_build_touch2touch(args) -> None:
  from data_prep import records  # pylint: disable=g-import-not-at-top
  from data_prep import touch2touch_layout as layout  # pylint: disable=g-import-not-at-top
  spec = _record_spec(args.resolution)
  _require_torch()
  try:
    tree = layout.discover(args.manual_dir, skip_bad=args.skip_bad)
  except layout.LayoutError as e:
    raise CliError(str(e)) from None
  _print_raw_summary(tree)
  import tensorflow_datasets as tfds  # pylint: disable=g-import-not-at-top
  from data_prep.builders.touch2touch import touch2touch_dataset_builder as b  # pylint: disable=g-import-not-at-top
  data_dir = _prepare_data_dir(args.data_dir)
  # Simulated files (simulate-raw's trees) are not the lab's: their statistics differ from
  # the published ones by design, so they are not compared.
  make = lambda: b.Builder(data_dir=data_dir, tool_names=layout.tool_names(tree.tools),
                           skip_bad=args.skip_bad, num_workers=args.workers, spec=spec,
                           compare_published=not layout.is_simulated(tree.root))
  try:
    # As for `build synthetic`, a failed build leaves no dataset behind.
    builder = _prepare(make, download_config=tfds.download.DownloadConfig(manual_dir=tree.root))
  except (records.RecordError, layout.LayoutError) as e:
    raise CliError(f"{e}\nNothing was written; fix the file or pass --skip-bad to leave "
                   "unusable files out") from None
  _finish_build(builder)
  report = os.path.join(os.fspath(builder.data_path), b.SKIP_REPORT)
  skipped = builder.info.metadata.get("num_skipped_files", 0)
  if skipped:
    print(f"Skipped {skipped} file(s); the list with reasons is in {report}")


def cmd_simulate_raw(args) -> None:
  from data_prep import touch2touch_layout as layout  # pylint: disable=g-import-not-at-top
  from data_prep.simulator import simulate  # pylint: disable=g-import-not-at-top
  config = _sim_config(args.config)
  tools = _tool_list(args.tools)
  _require_torch()
  out = os.path.abspath(os.path.expanduser(args.out))
  if os.path.exists(out) and (not os.path.isdir(out) or os.listdir(out)):
    raise CliError(f"--out {out} exists and is not an empty directory")
  grasps = min(args.grasps, config.num_grasps)
  items = [(t, g) for t in tools for g in range(grasps)]
  layout.write_raw_tree(
      (layout.RawGrasp(t, *simulate.simulate_grasp(config, t, g), index=g)
       for t, g in tqdm(items, desc="simulate-raw", unit=" grasps")), out)
  from data_prep import files  # pylint: disable=g-import-not-at-top
  files.write_json_atomic(os.path.join(out, layout.SIMULATED_MARKER),
                          {"simulator_config": args.config, "tools": tools, "grasps": grasps})
  print(f"Wrote {_count(len(items), 'grasp')} of {_count(len(tools), 'tool')} "
        f"({2 * len(items)} .pt files) to {out}")
  flag = "" if args.config == "full" else f" --resolution {args.config}"
  print(f"Build it: cttp-data build touch2touch --manual-dir {out} --data-dir DIR{flag}")


def cmd_show(args) -> None:
  from data_prep import contact_sheet  # pylint: disable=g-import-not-at-top
  config = _sim_config(args.config)
  grasps = [int(g) for g in args.grasps.split(",")] if args.grasps else [
      config.num_grasps // 2 - 10, config.num_grasps - 1]
  for g in grasps:
    if not 0 <= g < config.num_grasps:
      raise CliError(f"--grasps: grasp {g} is outside [0, {config.num_grasps}) for "
                     f"config {args.config!r}")
  path = contact_sheet.write_contact_sheet(args.out, config, _tool_list(args.tools), grasps,
                                           finger=args.finger)
  print(f"Wrote {path}")


def cmd_publish(args) -> None:
  from data_prep import publish  # pylint: disable=g-import-not-at-top
  try:
    version_dir = publish.publish(args.data_dir, os.path.abspath(args.out))
  except publish.PublishError as e:
    raise CliError(str(e)) from None
  print(f"Wrote the release {args.out} (dataset {version_dir}); check it with "
        f"cttp-data verify {args.out}")


def _verify_release(path: str) -> None:
  from data_prep import publish  # pylint: disable=g-import-not-at-top
  problems = publish.verify_release(path)
  if problems:
    more = f" (and {len(problems) - 1} more: {'; '.join(problems[1:4])})" if len(problems) > 1 else ""
    raise CliError(f"release {path}: {problems[0]}{more}")
  print(f"{path}: checksums match, TFDS and Croissant read it.")


def cmd_verify(args) -> None:
  from data_prep import publish  # pylint: disable=g-import-not-at-top
  from data_prep import verify  # pylint: disable=g-import-not-at-top
  if os.path.exists(os.path.join(args.dir, publish.CHECKSUMS)):
    _verify_release(args.dir)
    return
  found = []
  for root, dirs, files in os.walk(os.path.abspath(args.dir)):
    dirs[:] = sorted(d for d in dirs if not d.startswith("incomplete.") and d != "downloads")
    if verify.INFO_FILE in files:
      found.append(root)
  if not found:
    raise CliError(f"{args.dir}: no built dataset ({verify.INFO_FILE}) under it")
  problems = []
  for directory in found:
    try:
      shards = list(verify.shards(directory))
      damaged = verify.check_dataset(directory, full=True)
    except ValueError as e:
      damaged = [str(e)]
      shards = []
    problems += damaged
    print(f"{directory}: {len(shards)} shard(s), {len(damaged)} damaged")
  if problems:
    raise CliError("damaged dataset: " + "; ".join(problems))
  print("All shards hold the records dataset_info.json lists, and every record reads.")


def _presets_help() -> str:
  """The simulator presets, named as --config takes them (data_prep/simulator/presets.py)."""
  from data_prep.simulator import presets  # pylint: disable=g-import-not-at-top
  return (f"simulator preset: {', '.join(presets.PRESETS)} (NAME3: NAME plus a simulated "
          "DIGIT)")


def build_parser() -> argparse.ArgumentParser:
  """cttp-data's subcommands and their flags (one flat list, long as the CLI is)."""
  presets_help = _presets_help()
  parser = argparse.ArgumentParser(prog="cttp-data", description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--debug", action="store_true", help="tracebacks for errors in the input")
  sub = parser.add_subparsers(dest="command", required=True)

  sim = sub.add_parser("simulate", help="render grasps and print the simulator's speed")
  sim.add_argument("--config", default="full", help=presets_help)
  sim.add_argument("--tools", help="comma-separated tool names (default: all 12)")
  sim.add_argument("--grasps", type=positive_int, default=10, help="grasps per tool")
  sim.set_defaults(fn=cmd_simulate)

  build = sub.add_parser("build", help="build a TFDS dataset")
  build_sub = build.add_subparsers(dest="dataset", required=True)
  syn = build_sub.add_parser("synthetic", help="the simulated paired dataset")
  syn.add_argument("--config", default="demo", help=presets_help)
  syn.add_argument("--data-dir", required=True, help="TFDS data directory to write into")
  syn.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1,
                   help="rendering processes")
  syn.set_defaults(fn=cmd_build_synthetic)

  t2t = build_sub.add_parser("touch2touch", help="the lab's raw .pt files (needs torch)")
  t2t.add_argument("--manual-dir", required=True,
                   help="folder holding train/bubbles/... and train/gelslims/... (docs/paper_settings.md §1)")
  t2t.add_argument("--data-dir", required=True, help="TFDS data directory to write into")
  t2t.add_argument("--skip-bad", action="store_true",
                   help="leave unusable files out and list them in skipped_files.json "
                        "(default: stop at the first one)")
  t2t.add_argument("--workers", type=positive_int, default=None,
                   help="conversion processes (default: one per core, at most 4)")
  t2t.add_argument("--resolution", default="real", choices=("real", "demo", "tiny"),
                   help="image sizes to expect: the real sensors' (default) or a simulator "
                        "preset's, for trees from `simulate-raw --config demo|tiny`")
  t2t.set_defaults(fn=cmd_build_touch2touch)

  raw = sub.add_parser("simulate-raw",
                       help="write simulated grasps in the real Touch2Touch .pt layout (needs torch)")
  raw.add_argument("--config", default="full", help=presets_help)
  raw.add_argument("--out", required=True, help="folder to create (the manual dir to build from)")
  raw.add_argument("--tools", help="comma-separated tool names (default: all 12)")
  raw.add_argument("--grasps", type=positive_int, default=24, help="grasps per tool")
  raw.set_defaults(fn=cmd_simulate_raw)

  show = sub.add_parser("show", help="write a contact sheet PNG of simulated touches")
  show.add_argument("--config", default="full", help=presets_help)
  show.add_argument("--out", required=True, help="PNG path")
  show.add_argument("--tools", help="comma-separated tool names (default: all 12)")
  show.add_argument("--grasps", help="comma-separated grasp indices")
  show.add_argument("--finger", type=int, choices=(0, 1), default=0)
  show.set_defaults(fn=cmd_show)

  pub = sub.add_parser("publish", help="prepare a built dataset for sharing (data card, "
                                      "CITATIONS.bib, SHA256SUMS, Croissant)")
  pub.add_argument("--data-dir", required=True, help="a built dataset (version directory or parent)")
  pub.add_argument("--out", required=True, help="release folder to create")
  pub.set_defaults(fn=cmd_publish)

  check = sub.add_parser("verify", help="check every shard of the datasets under DIR against "
                                        "their dataset_info.json, reading every record; for a "
                                        "release (with SHA256SUMS), also its checksums and "
                                        "TFDS and Croissant reads")
  check.add_argument("dir", metavar="DIR", help="a dataset version directory or any parent")
  check.set_defaults(fn=cmd_verify)
  return parser


def main(argv=None) -> None:
  """cttp-data (the console entry, argv None: sys.argv, and warnings printed as
  `cttp-data: warning: ...`), or its subcommand for `argv`."""
  if argv is None:  # The console command: a process setting.
    from data_prep import data_warnings  # pylint: disable=g-import-not-at-top
    data_warnings.show_as("cttp-data")
  args = build_parser().parse_args(argv)
  try:
    args.fn(args)
  except (PermissionError, FileExistsError, NotADirectoryError, IsADirectoryError) as e:
    if args.debug:
      raise
    raise CliError(f"{e.filename}: {e.strerror}") from None


if __name__ == "__main__":
  main()
