r"""This machine's limits: matrix products and convolutions, XLA against PyTorch.

  python benchmarks/peak_flops.py                  # every op, fp32 and bf16, both frameworks
  python benchmarks/peak_flops.py --ops matmul --repeats 3

Each framework runs in its own subprocess: PyTorch (oneDNN/MKL, channels_last
convs), JAX with the project's CPU defaults (cttp_jax/runtime.py) and JAX with
XLA's oneDNN custom calls on top. An op is timed after one warm-up call, as
the median of --iters calls; GFLOP/s counts 2 FLOPs per multiply-add. The table
gives each row's GFLOP/s and its ratio to PyTorch's on the same op and dtype.

Ops: a 4096^3 matrix product; a 3x3 convolution at the demo model's widest
stage and at a ResNet-50 stage (NHWC, stride 1, 'same'), forward alone and
forward + both gradients (the training step's mix). Not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_util  # pylint: disable=g-import-not-at-top
from cttp_jax import runtime  # pylint: disable=g-import-not-at-top

# name: (batch, height=width, channels in = out). The demo model's 32x32 input
# reaches 8x8 at 64 channels; the paper's ResNet-50 at 224 has 56x56 x 64.
CONVS = {"conv_demo": (128, 8, 64), "conv_r50": (32, 56, 64)}
OPS = ("matmul", "conv_demo", "conv_demo_grad", "conv_r50", "conv_r50_grad")
FRAMEWORKS = {"torch": "", "jax": "", "jax-onednn": "--xla_cpu_experimental_onednn_custom_call=true"}


def flops(op: str, n: int) -> float:
  if op == "matmul":
    return 2.0 * n ** 3
  batch, size, channels = CONVS[op.removesuffix("_grad")]
  forward = 2.0 * batch * size * size * channels * channels * 9
  return 3 * forward if op.endswith("_grad") else forward


def median_ms(call, iters: int) -> float:
  call()
  times = []
  for _ in range(iters):
    t = time.perf_counter()
    call()
    times.append(time.perf_counter() - t)
  return 1e3 * statistics.median(times)


def jax_op(op: str, dtype: str, n: int):
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  dt = jnp.dtype(dtype)
  key_a, key_b = jax.random.split(jax.random.key(0))
  if op == "matmul":
    a, b = jax.random.normal(key_a, (n, n), dt), jax.random.normal(key_b, (n, n), dt)
    f = jax.jit(jnp.matmul)
    return lambda: f(a, b).block_until_ready()
  batch, size, channels = CONVS[op.removesuffix("_grad")]
  x = jax.random.normal(key_a, (batch, size, size, channels), dt)
  w = jax.random.normal(key_b, (3, 3, channels, channels), dt) * 0.05
  conv = lambda x, w: jax.lax.conv_general_dilated(
      x, w, (1, 1), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"))
  if op.endswith("_grad"):
    f = jax.jit(jax.grad(lambda x, w: jnp.sum(conv(x, w).astype(jnp.float32)), argnums=(0, 1)))
    return lambda: jax.block_until_ready(f(x, w))
  f = jax.jit(conv)
  return lambda: f(x, w).block_until_ready()


def torch_op(op: str, dtype: str, n: int):
  import torch  # pylint: disable=g-import-not-at-top
  dt = getattr(torch, dtype)
  gen = torch.Generator().manual_seed(0)
  if op == "matmul":
    a, b = torch.randn(n, n, generator=gen).to(dt), torch.randn(n, n, generator=gen).to(dt)
    return lambda: torch.matmul(a, b)
  batch, size, channels = CONVS[op.removesuffix("_grad")]
  x = torch.randn(batch, channels, size, size, generator=gen).to(dt)
  x = x.contiguous(memory_format=torch.channels_last)
  w = (torch.randn(channels, channels, 3, 3, generator=gen) * 0.05).to(dt)
  w = w.contiguous(memory_format=torch.channels_last)
  conv = lambda: torch.nn.functional.conv2d(x, w, padding=1)
  if not op.endswith("_grad"):
    def forward():
      with torch.no_grad():
        return conv()
    return forward
  x.requires_grad_(True)
  w.requires_grad_(True)
  return lambda: torch.autograd.grad(conv().float().sum(), (x, w))


def worker(framework: str, ops, dtypes, n: int, iters: int) -> None:
  make = torch_op if framework == "torch" else jax_op
  for op in ops:
    for dtype in dtypes:
      ms = median_ms(make(op, dtype, n), iters)
      print("RESULT " + json.dumps({"framework": framework, "op": op, "dtype": dtype, "ms": ms,
                                    "gflops": flops(op, n) / ms / 1e6}), flush=True)


def child_env(framework: str) -> dict:
  env = dict(os.environ)
  env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split()
                              if f not in runtime.CPU_XLA_FLAGS)
  if framework != "torch":
    env = runtime.with_xla_defaults(env)
    env["XLA_FLAGS"] = (env["XLA_FLAGS"] + " " + FRAMEWORKS[framework]).strip()
  return env


def run_round(args) -> list[dict]:
  rows = []
  for framework in args.frameworks.split(","):
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", framework, "--ops", args.ops,
           "--dtypes", args.dtypes, "--n", str(args.n), "--iters", str(args.iters)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=child_env(framework))
    if proc.returncode:
      print(f"[{framework}] failed:\n{proc.stderr[-2000:]}", file=sys.stderr)
    rows += [json.loads(l[len("RESULT "):]) for l in proc.stdout.splitlines()
             if l.startswith("RESULT ")]
  return rows


def table(rows: list[dict]) -> str:
  """Median GFLOP/s per (op, dtype, framework) and the ratio to torch's."""
  groups: dict[tuple, list[float]] = {}
  for r in rows:
    groups.setdefault((r["op"], r["dtype"], r["framework"]), []).append(r["gflops"])
  med = {k: statistics.median(v) for k, v in groups.items()}
  lines = [f"{'op':<16}{'dtype':<10}{'framework':<12}{'GFLOP/s':>9}{'/ torch':>9}"]
  for (op, dtype, framework), value in med.items():
    ref = med.get((op, dtype, "torch"))
    ratio = f"{value / ref:9.2f}" if ref else f"{'-':>9}"
    lines.append(f"{op:<16}{dtype:<10}{framework:<12}{value:9.0f}{ratio}")
  return "\n".join(lines)


def main(argv=None) -> list[dict]:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--ops", default=",".join(OPS))
  parser.add_argument("--dtypes", default="float32,bfloat16")
  parser.add_argument("--frameworks", default=",".join(FRAMEWORKS))
  parser.add_argument("--n", type=int, default=4096, help="matrix size")
  parser.add_argument("--iters", type=int, default=5)
  parser.add_argument("--repeats", type=int, default=2, help="rounds; frameworks alternate")
  parser.add_argument("--worker", help=argparse.SUPPRESS)
  args = parser.parse_args(argv)
  if args.worker:
    worker(args.worker, args.ops.split(","), args.dtypes.split(","), args.n, args.iters)
    return []
  print(json.dumps({"machine": bench_util.machine_info(), "load_before": os.getloadavg()}))
  rows = []
  for _ in range(args.repeats):
    rows += run_round(args)
  print(f"\nmedian of {args.repeats} rounds x {args.iters} calls; load average "
        f"{os.getloadavg()[0]:.2f}")
  print(table(rows))
  return rows


if __name__ == "__main__":
  main()
