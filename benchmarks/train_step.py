r"""Train-step benchmark: our jit step against a PyTorch reference, side by side.

  python benchmarks/train_step.py --model demo                 # demo config
  python benchmarks/train_step.py --model resnet50 --image 128 --batch 16
  python benchmarks/train_step.py --model demo --variants jax-before,jax,torch,torch-cl

Every measurement runs in its own subprocess (clean peak memory, its own XLA
flags), and the variants alternate over --repeats rounds so that machine load
hits them alike. A run times each step on its own and reports the median step
(robust to a busy neighbour) and the process CPU time per step. Prints one
JSON line per run, then a table of medians over the rounds with the ratio of
each variant to the reference (torch-cl when it is run). Not a test.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_util  # pylint: disable=g-import-not-at-top
from cttp_jax import runtime  # pylint: disable=g-import-not-at-top

# name: (framework, settings). "jax" is the project's default CPU path, as
# cttp-train runs it: materialised conv inputs (resnet.materialize), and the
# XLA flags, mimalloc and huge pages of cttp_jax/runtime.py.
# The other jax variants each change one thing, so the table says what each
# choice is worth.
VARIANTS = {
    # The step as it was before issue 8: none of these.
    "jax-before": ("jax", {"materialize": False, "xla_defaults": False, "thp": False,
                           "mimalloc": False}),
    "jax": ("jax", {}),
    "jax-nothp": ("jax", {"thp": False}),
    "jax-nomimalloc": ("jax", {"mimalloc": False}),  # The default before mimalloc.
    "jax-ynn": ("jax", {"xla_defaults": False}),  # YNNPACK convs (XLA's default)
    "jax-nomat": ("jax", {"materialize": False}),
    "jax-bf16": ("jax", {"dtype": "bfloat16"}),
    # Conv weight gradients as k*k matrix products, no transposes (cttp_jax/models/conv_grad.py).
    "jax-dotwgrad": ("jax", {"conv_weight_grad": "dots"}),
    # One encoder pass over both sensors (2N, one set of BN statistics): the
    # cost a fused per-sensor-group BatchNorm could reach at best.
    "jax-bf16-onednn": ("jax", {"dtype": "bfloat16",
                                "xla_flags": "--xla_cpu_experimental_onednn_custom_call=true"}),
    "jax-joint": ("jax", {"bn_mode": "joint"}),
    "jax-onednn": ("jax", {"xla_flags": "--xla_cpu_experimental_onednn_custom_call=true"}),
    "jax-fastmath": ("jax", {"xla_flags": "--xla_cpu_enable_fast_math=true"}),
    "jax-onednn-fastmath": ("jax", {"xla_flags": "--xla_cpu_experimental_onednn_custom_call=true "
                                                 "--xla_cpu_enable_fast_math=true"}),
    "jax-xnn": ("jax", {"xla_flags": "--xla_cpu_experimental_xnn_fusion_type=dot,eltwise,reduce"}),
    "jax-noynnreduce": ("jax", {"xla_flags": "--xla_cpu_experimental_ynn_fusion_type="
                                             "-individual_convolution,-reduce"}),
    "jax-vec512": ("jax", {"xla_flags": "--xla_cpu_prefer_vector_width=512"}),
    "jax-oldemitters": ("jax", {"xla_flags": "--xla_cpu_use_fusion_emitters=false"}),
    "jax-concsched": ("jax", {"xla_flags": "--xla_cpu_enable_concurrency_optimized_scheduler=true"}),
    "jax-1eigen": ("jax", {"xla_flags": "--xla_cpu_multi_thread_eigen=false"}),
    "torch": ("torch", {}),
    "torch-cl": ("torch", {"channels_last": True}),
    "torch-cl-thp": ("torch", {"channels_last": True, "thp": True}),
    "torch-cl-mimalloc": ("torch", {"channels_last": True, "mimalloc": True}),
    "torch-cl-bf16": ("torch", {"channels_last": True, "bf16": True}),
    # The tuned peer with CPU autocast: bf16 convs and matmuls on AMX.
    "torch-cl-mimalloc-bf16": ("torch", {"channels_last": True, "mimalloc": True, "bf16": True}),
}


def model_spec(name: str, image: int | None, batch: int | None) -> dict:
  if name in ("demo", "reference"):  # The same model; the reference preset's batch is 128.
    from cttp_jax.configs import loader  # pylint: disable=g-import-not-at-top
    c = loader.load_config(loader.config_path(name))
    return {"encoder": dict(c.model.encoder), "head_hidden_dim": c.model.head_hidden_dim,
            "head_out_dim": c.model.head_out_dim, "image": image or c.data.image_size,
            "batch": batch or c.train.global_batch_size}
  if name == "resnet50":
    return {"encoder": {"name": "resnet50", "width": 64}, "head_hidden_dim": 2048,
            "head_out_dim": 64, "image": image or 224, "batch": batch or 32}
  raise SystemExit(f"unknown --model {name!r}; use demo, reference or resnet50")


def jax_config(spec: dict, settings: dict):
  """The cttp_jax config of a model spec and a jax variant's settings."""
  from cttp_jax.configs import common  # pylint: disable=g-import-not-at-top
  config = common.base_config()
  config.model.encoder = dict(spec["encoder"])
  if "materialize" in settings:
    config.model.encoder["materialize_conv_inputs"] = settings["materialize"]
  if "conv_weight_grad" in settings:
    config.model.encoder["conv_weight_grad"] = settings["conv_weight_grad"]
  config.model.head_hidden_dim = spec["head_hidden_dim"]
  config.model.head_out_dim = spec["head_out_dim"]
  config.model.dtype = settings.get("dtype", "float32")
  if settings.get("bn_mode") == "joint":
    config.model.bn_mode, config.model.bn_running = "joint", "shared"
  config.data.image_size = spec["image"]
  return config


def run_jax(spec: dict, steps: int, warmup: int, settings: dict) -> dict:
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import sharding as sharding_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import state as state_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import step as step_lib  # pylint: disable=g-import-not-at-top
  config = jax_config(spec, settings)
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, total_steps=1000)
  mesh = sharding_lib.make_mesh()
  state = jax.device_put(state_lib.init_state(model, tx, config),
                         jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))
  rng = np.random.default_rng(0)
  shape = (spec["batch"], spec["image"], spec["image"], 3)
  # The batch is put on the device once: this times the step, not the copy.
  batch = sharding_lib.shard_batch({s: rng.normal(size=shape).astype(np.float32)
                             for s in model.sensors}, mesh, model.sensors)
  step = step_lib.compile_step(model, tx, config.loss.name, mesh)
  holder = {"state": state}

  def one_step():
    holder["state"], metrics = step(holder["state"], batch)
    jax.block_until_ready(metrics)
    return metrics

  out = bench_util.time_steps(one_step, steps, warmup)
  out["loss"] = float(out.pop("result")["loss"])
  out["versions"] = {"jax": jax.__version__}
  # XLA's FLOP count of the step (HLO cost analysis before compiling, 2 per
  # multiply-add), so the rate can be set against the machine's measured peak.
  cost = step.lower(holder["state"], batch).cost_analysis() or {}
  if "flops" in cost:
    out["step_gflop"] = float(cost["flops"]) / 1e9
    out["gflops_per_s"] = out["step_gflop"] / (out["step_ms"] / 1e3)
  return out


def run_torch(spec: dict, steps: int, warmup: int, settings: dict) -> dict:
  import torch  # pylint: disable=g-import-not-at-top
  import torch_reference  # pylint: disable=g-import-not-at-top
  torch.manual_seed(0)
  torch.set_num_threads(os.cpu_count() or 1)
  enc = dict(spec["encoder"])
  enc.pop("dtype", None)
  model = torch_reference.CTTP(enc, spec["head_hidden_dim"], spec["head_out_dim"])
  shape = (spec["batch"], 3, spec["image"], spec["image"])
  bubble, gelslim = torch.randn(shape), torch.randn(shape)
  if settings.get("channels_last"):
    model = model.to(memory_format=torch.channels_last)
    bubble = bubble.contiguous(memory_format=torch.channels_last)
    gelslim = gelslim.contiguous(memory_format=torch.channels_last)
  step = torch_reference.make_step(model, bf16=settings.get("bf16", False))
  out = bench_util.time_steps(lambda: step(bubble, gelslim), steps, warmup)
  out["loss"] = float(out.pop("result"))
  out["versions"] = {"torch": torch.__version__}
  return out


def worker(args) -> None:
  framework, settings = VARIANTS[args.worker]
  spec = model_spec(args.model, args.image, args.batch)
  run = run_jax if framework == "jax" else run_torch
  out = run(spec, args.steps, args.warmup, settings)
  out["pairs_per_s"] = spec["batch"] / (out["step_ms"] / 1e3)
  out.update(variant=args.worker, model=args.model, image=spec["image"], batch=spec["batch"],
             peak_rss_mb=bench_util.peak_rss_mb(),
             env={k: os.environ.get(k, "") for k in ("XLA_FLAGS", "GLIBC_TUNABLES", "LD_PRELOAD")})
  print("RESULT " + json.dumps(out), flush=True)


def child_env(name: str) -> dict:
  framework, settings = VARIANTS[name]
  env = dict(os.environ)
  # As runtime.setup() sets a command's process; torch runs without.
  env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split()
                              if f not in runtime.CPU_XLA_FLAGS)
  if framework == "jax" and settings.get("xla_defaults") is not False:
    env = runtime.with_xla_defaults(env)
  env["GLIBC_TUNABLES"] = ":".join(t for t in env.get("GLIBC_TUNABLES", "").split(":")
                                   if t and not t.startswith("glibc.malloc.hugetlb"))
  if settings.get("thp", framework == "jax"):
    env = runtime.with_huge_pages(env)
  library = runtime.mimalloc_path()
  if settings.get("mimalloc", framework == "jax") and library:
    env = runtime.with_mimalloc(env, library)
  if settings.get("xla_flags"):
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + settings["xla_flags"]).strip()
  return env


def main(argv=None) -> dict:
  parser = bench_util.model_parser(__doc__, steps=8, repeats=2)
  parser.add_argument("--warmup", type=int, default=2)
  parser.add_argument("--variants", default="jax-before,jax,torch,torch-cl")
  parser.add_argument("--reference", help="variant the ratio divides by (default torch-cl, "
                      "else the first torch variant)")
  args = parser.parse_args(argv)
  if args.worker:
    worker(args)
    return {}
  names = args.variants.split(",")
  unknown = [n for n in names if n not in VARIANTS]
  if unknown:
    raise SystemExit(f"unknown variant(s) {unknown}; choose from {', '.join(VARIANTS)}")
  print(json.dumps({"machine": bench_util.machine_info(), "load_before": os.getloadavg()}))
  results = {n: [] for n in names}
  for r in range(args.repeats):
    for name in names:  # Alternate, so load drifts hit every variant alike.
      cmd = [sys.executable, os.path.abspath(__file__), "--worker", name, "--model", args.model,
             "--steps", str(args.steps), "--warmup", str(args.warmup)]
      cmd += ["--image", str(args.image)] if args.image else []
      cmd += ["--batch", str(args.batch)] if args.batch else []
      proc = subprocess.run(cmd, capture_output=True, text=True, env=child_env(name))
      line = [l for l in proc.stdout.splitlines() if l.startswith("RESULT ")]
      if proc.returncode or not line:
        print(f"[{name}] failed:\n{proc.stderr[-2000:]}", file=sys.stderr)
        continue
      out = json.loads(line[-1][len("RESULT "):])
      out.update(round=r, load=os.getloadavg()[0])
      print(json.dumps(out), flush=True)
      results[name].append(out)
  reference = args.reference or ("torch-cl" if results.get("torch-cl") else
                                 next((n for n in names if VARIANTS[n][0] == "torch"
                                       and results[n]), None))
  table = bench_util.summarise(results, reference)
  spec = model_spec(args.model, args.image, args.batch)
  print(f"\n{args.model} {spec['image']}x{spec['image']}, batch {spec['batch']} per sensor; "
        f"median of {args.repeats} runs x {args.steps} steps; ratio = pairs/s / {reference}'s; "
        f"load average {os.getloadavg()[0]:.2f}")
  print(bench_util.format_table(table))
  return table


if __name__ == "__main__":
  main()
