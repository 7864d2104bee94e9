r"""One-GPU benchmark of the paper's train step: images/s and model-FLOPs utilisation.

  python benchmarks/gpu_step.py                          # ResNet-50, 224, batch 128, fp32
  python benchmarks/gpu_step.py --dtype bfloat16         # bf16 compute, fp32 parameters
  python benchmarks/gpu_step.py --image 64 --batch 4 --steps 2   # smoke test (runs on CPU)
  python benchmarks/gpu_step.py --flops-only             # FLOPs and planned memory, compiled not run

The step is cttp_jax.training.step's (both sensors through one shared ResNet-50,
projection head, NT-Xent, Adam), jitted with the state donated and the batch
already on the device. --batch counts pairs, as config.train.global_batch_size
does: batch 128 is 256 images per step.

FLOPs. The model-FLOPs count is measured, not assumed: XLA's cost analysis of
the encoder forward over one image (`jit(...).lower(...).compile()
.cost_analysis()['flops']`, 2 FLOPs per multiply-add), times 3 for forward +
backward, times the images per step. For ResNet-50 at 224 that forward is
about 8.2 GFLOPs, the "4.1 GFLOPs" usually quoted being multiply-adds. The
cost analysis of the whole compiled step (BatchNorm, head, loss, Adam
included) is printed beside it. MFU = model FLOPs per second / peak.

Peaks (dense, per GPU; H200 has the H100 SXM's compute):
  H100 SXM: bf16 989 TFLOP/s; TF32 495; fp32 without tensor cores 67.
fp32 here is float32 storage with XLA's default precision, which lets
convolutions and matmuls use TF32 tensor cores: its MFU is given against both
the TF32 and the plain fp32 peak. --precision highest forces true fp32 math.
"""

from __future__ import annotations

import argparse
import json
import time

# TFLOP/s by device kind substring: {compute: peak}.
PEAKS = {"H100": {"bfloat16": 989.0, "tf32": 495.0, "float32": 67.0},
         "H200": {"bfloat16": 989.0, "tf32": 495.0, "float32": 67.0}}


def peak_for(device_kind: str) -> dict | None:
  return next((v for k, v in PEAKS.items() if k.lower() in device_kind.lower()), None)


def encoder_forward_flops(model, image: int) -> float:
  """XLA's FLOPs count of the encoder forward over one image (eval mode)."""
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  from cttp_jax.models.resnet import make_resnet  # pylint: disable=g-import-not-at-top
  kwargs = dict(model.encoder)
  net = make_resnet(kwargs.pop("name"), **kwargs)
  x = jnp.zeros((1, image, image, 3), jnp.float32)
  variables = jax.eval_shape(lambda: net.init(jax.random.key(0, impl="rbg"), x, train=False))
  fwd = jax.jit(lambda v, x: net.apply(v, x, train=False))
  return float(fwd.lower(variables, x).compile().cost_analysis()["flops"])


def memory_gb(compiled) -> dict:
  """XLA's buffer assignment of the compiled step: what it holds at once (GiB).

  peak = arguments + outputs - donated (aliased) buffers + temporaries, the
  figure XLA plans for; on the platform it was compiled for (a CPU compile
  estimates a GPU's: fusion and scheduling differ, the buffers are the same
  activations).
  """
  m = compiled.memory_analysis()
  if m is None:
    return {}
  gib = lambda b: round(b / 2**30, 3)
  peak = (m.argument_size_in_bytes + m.output_size_in_bytes - m.alias_size_in_bytes
          + m.temp_size_in_bytes)
  return {"arguments_gb": gib(m.argument_size_in_bytes), "outputs_gb": gib(m.output_size_in_bytes),
          "aliased_gb": gib(m.alias_size_in_bytes), "temporaries_gb": gib(m.temp_size_in_bytes),
          "planned_peak_gb": gib(peak)}


def main(argv=None) -> dict:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--image", type=int, default=224)
  parser.add_argument("--batch", type=int, default=128, help="pairs per step")
  parser.add_argument("--dtype", default="float32", choices=["float32", "bfloat16"])
  parser.add_argument("--precision", default="default", choices=["default", "highest"],
                      help="jax_default_matmul_precision ('highest' = true fp32 math)")
  parser.add_argument("--steps", type=int, default=20)
  parser.add_argument("--warmup", type=int, default=3)
  parser.add_argument("--flops-only", action="store_true",
                      help="print the FLOPs counts and XLA's planned memory (compiles, runs "
                      "nothing; works on CPU)")
  args = parser.parse_args(argv)

  from cttp_jax import runtime  # pylint: disable=g-import-not-at-top
  runtime.set_xla_defaults()  # The CPU flags cttp-train runs with (a CPU smoke test).
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from jax.sharding import NamedSharding, PartitionSpec as P  # pylint: disable=g-import-not-at-top
  from cttp_jax.configs import paper  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import sharding as sharding_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import state as state_lib  # pylint: disable=g-import-not-at-top
  from cttp_jax.training import step as step_lib  # pylint: disable=g-import-not-at-top
  if args.precision == "highest":
    jax.config.update("jax_default_matmul_precision", "highest")

  config = paper.get_config()
  config.data.image_size = args.image
  config.train.global_batch_size = args.batch
  config.model.dtype = args.dtype
  device = jax.devices()[0]
  mesh = sharding_lib.make_mesh(jax.devices()[:1])  # One GPU: the figure is per device.
  model = state_lib.create_model(config)
  tx = state_lib.make_optimizer(config, total_steps=1000)
  state = jax.device_put(state_lib.init_state(model, tx, config), NamedSharding(mesh, P()))
  shape = (args.batch, args.image, args.image, 3)
  rng = np.random.default_rng(0)
  batch = sharding_lib.shard_batch({s: rng.normal(size=shape).astype(np.float32)
                             for s in model.sensors}, mesh, model.sensors)
  step = step_lib.compile_step(model, tx, config.loss.name, mesh)

  t0 = time.perf_counter()
  compiled = step.lower(state, batch).compile()
  compile_s = time.perf_counter() - t0
  step_flops_xla = float((compiled.cost_analysis() or {}).get("flops", float("nan")))
  images = 2 * args.batch
  fwd_flops = encoder_forward_flops(model, args.image)
  model_flops = 3 * fwd_flops * images
  if args.flops_only:
    out = {"image": args.image, "images_per_step": images,
           "encoder_forward_gflops_per_image": round(fwd_flops / 1e9, 3),
           "model_tflops_per_step": round(model_flops / 1e12, 4),
           "xla_step_tflops": round(step_flops_xla / 1e12, 4), "compiled_on": device.platform,
           "dtype": args.dtype, "pairs_per_step": args.batch, "memory": memory_gb(compiled)}
    print(json.dumps(out, indent=1))
    return out
  for _ in range(args.warmup):
    state, metrics = compiled(state, batch)
  jax.block_until_ready(metrics)
  t0 = time.perf_counter()
  for _ in range(args.steps):  # Dispatch is asynchronous: one sync at the end.
    state, metrics = compiled(state, batch)
  jax.block_until_ready(metrics)
  step_s = (time.perf_counter() - t0) / args.steps

  achieved = model_flops / step_s / 1e12
  out = {"device": device.device_kind, "platform": device.platform, "image": args.image,
         "pairs_per_step": args.batch, "images_per_step": images, "dtype": args.dtype,
         "precision": args.precision, "compile_s": round(compile_s, 1),
         "step_ms": round(1e3 * step_s, 2), "images_per_s": round(images / step_s, 1),
         "pairs_per_s": round(args.batch / step_s, 1),
         "encoder_forward_gflops_per_image": round(fwd_flops / 1e9, 3),
         "model_tflops_per_step": round(model_flops / 1e12, 4),
         "xla_step_tflops": round(step_flops_xla / 1e12, 4),
         "achieved_model_tflops_per_s": round(achieved, 2),
         "loss": float(metrics["loss"]), "jax": jax.__version__,
         "memory": memory_gb(compiled)}
  stats = device.memory_stats() or {}
  if "peak_bytes_in_use" in stats:
    out["peak_memory_gb"] = round(stats["peak_bytes_in_use"] / 2**30, 2)
  peak = peak_for(device.device_kind)
  if peak:
    if args.dtype == "bfloat16":
      out["mfu_vs_bf16_peak"] = round(achieved / peak["bfloat16"], 4)
    else:
      out["mfu_vs_tf32_peak"] = round(achieved / peak["tf32"], 4)
      out["mfu_vs_fp32_peak"] = round(achieved / peak["float32"], 4)
  print(json.dumps(out, indent=1))
  return out


if __name__ == "__main__":
  main()
