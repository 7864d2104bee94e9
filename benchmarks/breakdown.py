r"""Where the CPU train step spends its time, JAX and PyTorch side by side.

  python benchmarks/breakdown.py --model demo               # timed pieces
  python benchmarks/breakdown.py --model demo --profile     # per-op categories

Pieces (encoder = one shared ResNet, N images of one sensor, times in ms):
  fwd_eval      forward, BatchNorm with running statistics
  fwd_train     forward, BatchNorm with batch statistics
  fwdbwd_eval   forward + backward to the parameters, running-statistics BN
  fwdbwd        forward + backward, batch-statistics BN (as in training)
  fwdbwd_2n     the same over 2N images: one pass over both sensors, the cost
                of a fused per-sensor-group BatchNorm at best
  step          the whole train step (both sensors, head, NT-Xent, Adam)
So fwdbwd - fwdbwd_eval is the cost of training-mode BatchNorm, 2 x fwdbwd
against fwdbwd_2n what one pass over both sensors could save, and
step - 2 x fwdbwd the head, loss and optimiser.

--profile traces the JAX step and sums XLA op time by category (see
xla_profile.py), and prints torch.profiler's top operators for the reference.
Each framework runs in its own subprocess, alternating over --repeats.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_util  # pylint: disable=g-import-not-at-top
import train_step  # pylint: disable=g-import-not-at-top

PIECES = ("fwd_eval", "fwd_train", "fwdbwd_eval", "fwdbwd", "fwdbwd_2n", "step")


def jax_pieces(spec: dict, steps: int, profile: bool) -> dict:
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from cttp_jax.models.resnet import make_resnet  # pylint: disable=g-import-not-at-top
  kwargs = dict(spec["encoder"])
  net = make_resnet(kwargs.pop("name"), **kwargs)
  rng = np.random.default_rng(0)
  shape = (spec["batch"], spec["image"], spec["image"], 3)
  x = jnp.asarray(rng.normal(size=shape), jnp.float32)
  x2 = jnp.concatenate([x, x[::-1]])
  variables = jax.jit(lambda: net.init(jax.random.key(0, impl="rbg"), x, train=False))()
  params, stats = variables["params"], variables["batch_stats"]

  def features(p, images, train):
    if not train:
      return net.apply({"params": p, "batch_stats": stats}, images, train=False)
    return net.apply({"params": p, "batch_stats": stats}, images, train=True,
                     mutable=["batch_stats"])[0]

  def grads(train):
    return jax.jit(jax.grad(lambda p, images: jnp.sum(features(p, images, train) ** 2)))

  fns = {"fwd_eval": (jax.jit(lambda p, i: features(p, i, False)), x),
         "fwd_train": (jax.jit(lambda p, i: features(p, i, True)), x),
         "fwdbwd_eval": (grads(False), x), "fwdbwd": (grads(True), x),
         "fwdbwd_2n": (grads(True), x2)}
  out = {}
  for name, (fn, images) in fns.items():
    run = lambda fn=fn, images=images: jax.block_until_ready(fn(params, images))
    t = bench_util.time_steps(run, steps, warmup=1)
    out[name] = {"ms": t["step_ms"], "cpu_ms": t["cpu_ms"]}
  step_settings = {}
  step = train_step.run_jax(spec, steps, 1, step_settings)
  out["step"] = {"ms": step["step_ms"], "cpu_ms": step["cpu_ms"]}
  if profile:
    out["profile"] = profile_jax_step(spec)
  return out


def profile_jax_step(spec: dict) -> dict:
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  import xla_profile  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import sharding as sharding_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import state as state_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import step as step_lib  # pylint: disable=g-import-not-at-top
  config = train_step.jax_config(spec, {})
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, total_steps=1000)
  mesh = sharding_lib.make_mesh()
  state = state_lib.init_state(model, tx, config)
  shape = (spec["batch"], spec["image"], spec["image"], 3)
  batch = sharding_lib.shard_batch({s: np.random.default_rng(0).normal(size=shape).astype(np.float32)
                             for s in model.sensors}, mesh, model.sensors)
  # Not donated here, so the same state can be stepped again and again.
  step = jax.jit(lambda st, b: step_lib.train_step(st, b, None, model=model, tx=tx,
                                                loss_name=config.loss.name))
  compiled = step.lower(state, batch).compile()
  jax.block_until_ready(compiled(state, batch))
  return xla_profile.profile(lambda: compiled(state, batch)[1], compiled.as_text())


def torch_pieces(spec: dict, steps: int, profile: bool) -> dict:
  import torch  # pylint: disable=g-import-not-at-top
  import torch_reference  # pylint: disable=g-import-not-at-top
  torch.manual_seed(0)
  torch.set_num_threads(os.cpu_count() or 1)
  enc = dict(spec["encoder"])
  enc.pop("materialize_conv_inputs", None)
  net = torch_reference.ResNet(**enc).to(memory_format=torch.channels_last)
  shape = (spec["batch"], 3, spec["image"], spec["image"])
  x = torch.randn(shape).contiguous(memory_format=torch.channels_last)
  x2 = torch.cat([x, x.flip(0)]).contiguous(memory_format=torch.channels_last)

  def fwd(train):
    net.train(train)
    with torch.no_grad():
      net(x)

  def fwdbwd(train, images):
    net.train(train)
    net.zero_grad(set_to_none=True)
    (net(images) ** 2).sum().backward()

  fns = {"fwd_eval": lambda: fwd(False), "fwd_train": lambda: fwd(True),
         "fwdbwd_eval": lambda: fwdbwd(False, x), "fwdbwd": lambda: fwdbwd(True, x),
         "fwdbwd_2n": lambda: fwdbwd(True, x2)}
  out = {}
  for name, fn in fns.items():
    t = bench_util.time_steps(fn, steps, warmup=1)
    out[name] = {"ms": t["step_ms"], "cpu_ms": t["cpu_ms"]}
  step = train_step.run_torch(spec, steps, 1, {"channels_last": True})
  out["step"] = {"ms": step["step_ms"], "cpu_ms": step["cpu_ms"]}
  if profile:
    out["profile"] = profile_torch_step(spec)
  return out


def profile_torch_step(spec: dict) -> dict:
  import torch  # pylint: disable=g-import-not-at-top
  from torch.profiler import ProfilerActivity, profile  # pylint: disable=g-import-not-at-top
  import torch_reference  # pylint: disable=g-import-not-at-top
  enc = dict(spec["encoder"])
  enc.pop("materialize_conv_inputs", None)
  model = torch_reference.CTTP(enc, spec["head_hidden_dim"], spec["head_out_dim"])
  model = model.to(memory_format=torch.channels_last)
  shape = (spec["batch"], 3, spec["image"], spec["image"])
  a, b = (torch.randn(shape).contiguous(memory_format=torch.channels_last) for _ in range(2))
  step = torch_reference.make_step(model)
  step(a, b)
  with profile(activities=[ProfilerActivity.CPU]) as prof:
    for _ in range(3):
      step(a, b)
  rows = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)[:12]
  return {"top_ops": [{"op": e.key, "ms": round(e.self_cpu_time_total / 1e3 / 3, 2),
                       "calls": e.count // 3} for e in rows]}


def worker(framework: str, args) -> None:
  spec = train_step.model_spec(args.model, args.image, args.batch)
  fn = jax_pieces if framework == "jax" else torch_pieces
  print("RESULT " + json.dumps(fn(spec, args.steps, args.profile)), flush=True)


def main(argv=None) -> None:
  parser = bench_util.model_parser(__doc__, steps=5, repeats=1)
  parser.add_argument("--profile", action="store_true")
  args = parser.parse_args(argv)
  if args.worker:
    worker(args.worker, args)
    return
  print(json.dumps({"machine": bench_util.machine_info(), "load_before": os.getloadavg()}))
  runs = {"jax": [], "torch": []}
  for _ in range(args.repeats):
    for framework in runs:
      # The same environment as train_step's "jax" and "torch-cl" variants.
      env = train_step.child_env("jax" if framework == "jax" else "torch-cl")
      if args.profile and framework == "jax":
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_cpu_enable_xprof_traceme=true").strip()
      cmd = [sys.executable, os.path.abspath(__file__), "--worker", framework, "--model",
             args.model, "--steps", str(args.steps)] + (["--profile"] if args.profile else [])
      cmd += ["--image", str(args.image)] if args.image else []
      cmd += ["--batch", str(args.batch)] if args.batch else []
      proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
      line = [l for l in proc.stdout.splitlines() if l.startswith("RESULT ")]
      if proc.returncode or not line:
        print(f"[{framework}] failed:\n{proc.stderr[-2000:]}", file=sys.stderr)
        continue
      runs[framework].append(json.loads(line[-1][len("RESULT "):]))
      print(json.dumps({framework: runs[framework][-1]}), flush=True)
  spec = train_step.model_spec(args.model, args.image, args.batch)
  print(f"\n{args.model} {spec['image']}x{spec['image']}, N={spec['batch']}; median ms of "
        f"{args.repeats} runs (CPU ms in brackets); torch in channels_last; "
        f"load average {os.getloadavg()[0]:.2f}")
  print(f"{'piece':<13}{'jax':>18}{'torch-cl':>18}{'jax/torch':>11}")
  for piece in PIECES:
    med = {f: (statistics.median(r[piece]["ms"] for r in rs),
               statistics.median(r[piece]["cpu_ms"] for r in rs)) if rs else (None, None)
           for f, rs in runs.items()}
    cell = lambda m: f"{m[0]:8.1f} ({m[1]:6.0f})" if m[0] else f"{'-':>17}"
    ratio = f"{med['jax'][0] / med['torch'][0]:.2f}" if med["jax"][0] and med["torch"][0] else "-"
    print(f"{piece:<13}{cell(med['jax']):>18}{cell(med['torch']):>18}{ratio:>11}")
  for framework, rs in runs.items():
    if rs and "profile" in rs[-1]:
      prof = rs[-1]["profile"]
      print(f"\n{framework} step profile (ms per step):")
      for k, v in prof.get("ms_by_category", {}).items():
        print(f"  {k:<14}{v:8.1f}")
      if "traced_ms" in prof:
        print(f"  {'(traced sum)':<14}{prof['traced_ms']:8.1f}")
      for op in prof["top_ops"]:
        print(f"    {op['ms']:8.2f}  {op.get('category', op.get('calls', '')):<12}  {op['op'][:60]}")


if __name__ == "__main__":
  main()
