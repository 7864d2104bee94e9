r"""Train-step benchmark: our jit step against a PyTorch reference, side by side.

  python benchmarks/train_step.py --model demo                 # demo config
  python benchmarks/train_step.py --model resnet50 --image 128 --batch 32
  python benchmarks/train_step.py --model demo --variants jax,jax-bf16,torch,torch-cl

Every measurement runs in its own subprocess (clean peak memory, its own XLA
flags), and the variants alternate over --repeats rounds so that machine load
hits them alike. Prints one JSON line per run, then a table of medians with
the ratio of each variant to the first torch variant. Not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

VARIANTS = {
    # name: (framework, settings)
    "jax": ("jax", {}),
    "jax-bf16": ("jax", {"dtype": "bfloat16"}),
    "jax-onednn": ("jax", {"xla_flags": "--xla_cpu_experimental_onednn_custom_call=true"}),
    "jax-nothunk": ("jax", {"xla_flags": "--xla_cpu_use_thunk_runtime=false"}),
    "torch": ("torch", {}),
    "torch-cl": ("torch", {"channels_last": True}),
}


def model_spec(name: str, image: int | None, batch: int | None) -> dict:
  if name == "demo":
    from cttp_jax.configs import demo  # pylint: disable=g-import-not-at-top
    c = demo.get_config()
    return {"encoder": dict(c.model.encoder), "head_hidden_dim": c.model.head_hidden_dim,
            "head_out_dim": c.model.head_out_dim, "image": image or c.data.image_size,
            "batch": batch or c.train.global_batch_size}
  if name == "resnet50":
    return {"encoder": {"name": "resnet50", "width": 64}, "head_hidden_dim": 2048,
            "head_out_dim": 64, "image": image or 224, "batch": batch or 32}
  raise SystemExit(f"unknown --model {name!r}; use demo or resnet50")


def _peak_rss_mb() -> float:
  return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run_jax(spec: dict, steps: int, warmup: int, dtype: str) -> dict:
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from cttp_jax import train  # pylint: disable=g-import-not-at-top
  from cttp_jax.configs import common  # pylint: disable=g-import-not-at-top
  config = common.base_config()
  config.model.encoder = spec["encoder"]
  config.model.head_hidden_dim = spec["head_hidden_dim"]
  config.model.head_out_dim = spec["head_out_dim"]
  config.model.dtype = dtype
  config.data.image_size = spec["image"]
  model = train.create_model(config)
  tx = train.make_optimizer(config, total_steps=1000)
  mesh = train.make_mesh()
  state = jax.device_put(train.init_state(model, tx, config),
                         jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))
  rng = np.random.default_rng(0)
  shape = (spec["batch"], spec["image"], spec["image"], 3)
  batch = train.shard_batch({s: rng.normal(size=shape).astype(np.float32)
                             for s in model.sensors}, mesh, model.sensors)
  step = train.compile_step(model, tx, config.loss.name, mesh)
  t0 = time.perf_counter()
  state, metrics = step(state, batch)
  jax.block_until_ready(metrics)
  compile_s = time.perf_counter() - t0
  for _ in range(warmup):
    state, metrics = step(state, batch)
  jax.block_until_ready(metrics)
  t0 = time.perf_counter()
  for _ in range(steps):
    state, metrics = step(state, batch)
  jax.block_until_ready(metrics)
  elapsed = time.perf_counter() - t0
  return {"compile_s": compile_s, "step_ms": 1e3 * elapsed / steps,
          "pairs_per_s": steps * spec["batch"] / elapsed, "loss": float(metrics["loss"]),
          "versions": {"jax": jax.__version__}}


def run_torch(spec: dict, steps: int, warmup: int, channels_last: bool) -> dict:
  import torch  # pylint: disable=g-import-not-at-top
  sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
  import torch_reference  # pylint: disable=g-import-not-at-top
  torch.manual_seed(0)
  torch.set_num_threads(os.cpu_count() or 1)
  enc = dict(spec["encoder"])
  enc.pop("dtype", None)
  model = torch_reference.CTTP(enc, spec["head_hidden_dim"], spec["head_out_dim"])
  shape = (spec["batch"], 3, spec["image"], spec["image"])
  bubble, gelslim = torch.randn(shape), torch.randn(shape)
  if channels_last:
    model = model.to(memory_format=torch.channels_last)
    bubble = bubble.contiguous(memory_format=torch.channels_last)
    gelslim = gelslim.contiguous(memory_format=torch.channels_last)
  step = torch_reference.make_step(model)
  t0 = time.perf_counter()
  loss = step(bubble, gelslim)
  first_s = time.perf_counter() - t0
  for _ in range(warmup):
    step(bubble, gelslim)
  t0 = time.perf_counter()
  for _ in range(steps):
    loss = step(bubble, gelslim)
  elapsed = time.perf_counter() - t0
  return {"compile_s": first_s, "step_ms": 1e3 * elapsed / steps,
          "pairs_per_s": steps * spec["batch"] / elapsed, "loss": float(loss),
          "versions": {"torch": torch.__version__}}


def worker(args) -> None:
  framework, settings = VARIANTS[args.worker]
  spec = model_spec(args.model, args.image, args.batch)
  if framework == "jax":
    out = run_jax(spec, args.steps, args.warmup, settings.get("dtype", "float32"))
  else:
    out = run_torch(spec, args.steps, args.warmup, settings.get("channels_last", False))
  out.update(variant=args.worker, model=args.model, image=spec["image"], batch=spec["batch"],
             peak_rss_mb=_peak_rss_mb())
  print("RESULT " + json.dumps(out))


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--model", default="demo")
  parser.add_argument("--image", type=int)
  parser.add_argument("--batch", type=int)
  parser.add_argument("--steps", type=int, default=10)
  parser.add_argument("--warmup", type=int, default=2)
  parser.add_argument("--repeats", type=int, default=2)
  parser.add_argument("--variants", default="jax,torch,torch-cl")
  parser.add_argument("--worker", help=argparse.SUPPRESS)
  args = parser.parse_args()
  if args.worker:
    worker(args)
    return
  names = args.variants.split(",")
  unknown = [n for n in names if n not in VARIANTS]
  if unknown:
    raise SystemExit(f"unknown variant(s) {unknown}; choose from {', '.join(VARIANTS)}")
  results = {n: [] for n in names}
  for r in range(args.repeats):
    for name in names:  # Alternate, so load drifts hit every variant alike.
      env = dict(os.environ)
      flags = VARIANTS[name][1].get("xla_flags")
      if flags:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + flags).strip()
      cmd = [sys.executable, os.path.abspath(__file__), "--worker", name, "--model", args.model,
             "--steps", str(args.steps), "--warmup", str(args.warmup)]
      cmd += ["--image", str(args.image)] if args.image else []
      cmd += ["--batch", str(args.batch)] if args.batch else []
      proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
      line = [l for l in proc.stdout.splitlines() if l.startswith("RESULT ")]
      if proc.returncode or not line:
        print(f"[{name}] failed:\n{proc.stderr[-2000:]}", file=sys.stderr)
        continue
      out = json.loads(line[-1][len("RESULT "):])
      out["round"] = r
      print(json.dumps(out), flush=True)
      results[name].append(out)
  reference = next((n for n in names if VARIANTS[n][0] == "torch" and results[n]), None)
  ref_rate = statistics.median(o["pairs_per_s"] for o in results[reference]) if reference else None
  print(f"\n{'variant':<14}{'pairs/s':>10}{'step ms':>10}{'compile s':>11}{'peak MB':>10}"
        f"{'ratio':>8}   (median of {args.repeats}; ratio vs {reference})")
  for name in names:
    if not results[name]:
      continue
    med = lambda k: statistics.median(o[k] for o in results[name])
    ratio = f"{med('pairs_per_s') / ref_rate:.2f}" if ref_rate else "-"
    print(f"{name:<14}{med('pairs_per_s'):>10.1f}{med('step_ms'):>10.1f}{med('compile_s'):>11.1f}"
          f"{med('peak_rss_mb'):>10.0f}{ratio:>8}")


if __name__ == "__main__":
  main()
