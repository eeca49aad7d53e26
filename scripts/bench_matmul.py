"""The agent's dense-layer GEMMs alone: does the paper's width of 300 cost more per FLOP than a
width the GPU's tiles divide (256, 320)?

The 8-seed bf16 update's trace (thirty-sixth session, H100) has its dense layers on cuBLAS kernels
named `cutlass_80_tensorop_bf16_s16816gemm_*` (Ampere kernels, not Hopper's wgmma ones) at
~90 TFLOP/s. This times, per width W, the three GEMMs of one Dense layer W -> W over M rows
(forward x @ w, the input gradient g @ w.T, the weight gradient x.T @ g), M = 8 seeds x 15
imagined steps x 2,500 starts by default, and prints TFLOP/s per GEMM.

`--seeds S` splits the M rows over S seeds as the vmapped update has them (batched GEMMs of M / S
rows each). `--dw-chunks P,...` adds the weight gradient as the agent's `networks.weight_grad`
computes it with AgentConfig.dw_chunks = P (the rows cut into P blocks, one batched GEMM, then a
sum: split-K written out; f32 out, where `dw x.T@g` is bf16 out in bf16), one row per P.

  python scripts/bench_matmul.py --widths 256,300,304,320 --dtypes bfloat16,float32 --out mm.json
  python scripts/bench_matmul.py --widths 320 --dtypes bfloat16 --seeds 1,8 --dw-chunks 4,16,64
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402

from mjx_infopower import outputs  # noqa: E402
from mjx_infopower.agents import networks  # noqa: E402

GEMMS = {
    "fwd x@w": lambda x, g, w: x @ w,
    "dx g@w.T": lambda x, g, w: g @ w.T,
    "dw x.T@g": lambda x, g, w: x.T @ g,
}


def time_call(fn, args, iters):
  out = jax.block_until_ready(fn(*args))   # compile + warm-up
  t0 = time.perf_counter()
  for _ in range(iters):
    out = fn(*args)
  jax.block_until_ready(out)
  return (time.perf_counter() - t0) / iters


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--widths", default="256,300,304,320")
  p.add_argument("--rows", type=int, default=8 * 15 * 2500)
  p.add_argument("--dtypes", default="bfloat16,float32")
  p.add_argument("--seeds", default="1", help="comma separated: the rows split over this many "
                 "seeds, vmapped (1 = one GEMM of --rows rows)")
  p.add_argument("--dw-chunks", default="", help="comma separated P >= 1: also time "
                 "networks.weight_grad(x, g, P), the weight gradient (f32 out) split into P row "
                 "blocks (1: one GEMM with an f32 output, the hoisted scans' form)")
  p.add_argument("--iters", type=int, default=20)
  p.add_argument("--out", default="matmul.json")
  outputs.add_overwrite_flag(p)
  args = p.parse_args(argv)
  outputs.check_new(p, args, args.out)
  seeds = [int(v) for v in args.seeds.split(",")]
  chunks = [int(v) for v in args.dw_chunks.split(",") if v]
  bad = [s for s in seeds if s < 1 or args.rows % s] + [c for c in chunks if c < 1]
  if bad:
    p.error(f"--seeds must divide --rows {args.rows} and --dw-chunks be >= 1; got {bad}")
  gemms = dict(GEMMS)
  for c in chunks:
    gemms[f"dw /{c}"] = lambda x, g, w, c=c: networks.weight_grad(x, g, c)
  rows = []
  print(f"device: {jax.devices()[0].device_kind}; M = {args.rows} rows")
  print("| dtype | width | seeds | gemm | ms | TFLOP/s |\n|---|---|---|---|---|---|")
  for dtype in args.dtypes.split(","):
    for width in [int(w) for w in args.widths.split(",")]:
      for n in seeds:
        k = jax.random.split(jax.random.PRNGKey(width), 3)
        x = jax.random.normal(k[0], (n, args.rows // n, width), dtype)
        g = jax.random.normal(k[1], (n, args.rows // n, width), dtype)
        w = jax.random.normal(k[2], (n, width, width), dtype)
        if n == 1:
          x, g, w = x[0], g[0], w[0]
        for name, f in gemms.items():
          s = time_call(jax.jit(jax.vmap(f) if n > 1 else f), (x, g, w), args.iters)
          tflops = 2.0 * args.rows * width * width / s / 1e12
          rows.append({"dtype": dtype, "width": width, "seeds": n, "gemm": name, "rows": args.rows,
                       "ms": s * 1e3, "tflops": tflops})
          print(f"| {dtype} | {width} | {n} | {name} | {s * 1e3:.3f} | {tflops:.1f} |", flush=True)
        with open(args.out, "w") as f:   # after every row: a call cut short keeps what it measured
          json.dump({"device": jax.devices()[0].device_kind, "rows": rows}, f, indent=2)
  return 0


if __name__ == "__main__":
  sys.exit(main())
