"""FLOPs of one agent update (XLA's cost analysis of the lowered program), one seed and vmapped
over seeds, at the paper's sizes (B = T = 50, 64x64, 6 actions) with the GPU's "auto" choices:
the compute floor beside a measured update time, and the TFLOP/s that time achieves.

    python scripts/flops_update.py [--variant infopower-nwj] [--seeds 0,8] [--ms 8.47,45.2]

XLA's cost analysis counts a while loop's body once, whatever its trip count (checked: a
10-step scan of a matmul counts 1/10 of its FLOPs), so the scans are lowered fully unrolled here
(`scan_unroll` = the longest scan): the FLOPs do not depend on the unroll, the count then does
not miss any step. The seed-looped convs (agents/conv.py) unroll their loop over up to
_UNROLL_MAX seeds, so they count in full too. Runs on the CPU in seconds (it only lowers).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402

from mjx_infopower import agents, outputs  # noqa: E402
from mjx_infopower.agents import config as agents_config  # noqa: E402
from mjx_infopower.train import cli  # noqa: E402
from scripts.bench_agent import make_runner, random_batch  # noqa: E402


def update_flops(variant: str, seeds: int, batch: int = 50, length: int = 50, image: int = 64,
                 action_size: int = 6, dtype: str = "bfloat16", **overrides) -> float:
  """FLOPs of one update of `seeds` vmapped seeds (0: one seed without vmap), every scan unrolled."""
  cfg = agents_config.load(variant, overrides)
  overrides = {"scan_unroll": max(length, cfg.horizon), **overrides}
  agent = agents.make(variant, (image, image, 3), action_size, compute_dtype=dtype, **overrides)
  run, init = make_runner(agent, seeds, 1)   # one update per call
  keys = jax.random.split(jax.random.PRNGKey(0), seeds) if seeds else jax.random.PRNGKey(0)
  ts = jax.eval_shape(init, keys)
  b = jax.eval_shape(lambda k: random_batch(k, seeds, batch, length, image, action_size),
                     jax.random.PRNGKey(1))
  ca = run.lower(ts, b, keys).cost_analysis()
  ca = ca[0] if isinstance(ca, (list, tuple)) else ca
  return float(ca["flops"])


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--variant", default="infopower-nwj")
  p.add_argument("--seeds", default="0,8", help="comma-separated; 0 = one seed without vmap")
  p.add_argument("--dtype", default="bfloat16")
  p.add_argument("--ms", default="", help="measured ms per update, one per --seeds entry: prints "
                 "the TFLOP/s each achieves")
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="AgentConfig override, value parsed as JSON")
  p.add_argument("--out", default="")
  outputs.add_overwrite_flag(p)
  args = p.parse_args(argv)
  if args.out:
    outputs.check_new(p, args, args.out)
  seeds = [int(s) for s in args.seeds.split(",")]
  ms = [float(m) for m in args.ms.split(",")] if args.ms else []
  if ms and len(ms) != len(seeds):
    p.error(f"--ms needs one time per --seeds entry ({len(seeds)}), got {len(ms)}")
  agents_config._gpu = lambda: True   # the "auto" choices (conv_impl, alignments) as a GPU makes them
  overrides = cli.parse_overrides(args.set)
  rows = []
  print("| seeds | GFLOP per update | ms at 500 TFLOP/s | ms at 250 | measured ms | TFLOP/s achieved |")
  print("|---|---|---|---|---|---|")
  for i, n in enumerate(seeds):
    fl = update_flops(args.variant, n, dtype=args.dtype, **overrides)
    row = {"seeds": n, "flops": fl}
    cells = [f"{max(n, 1)}", f"{fl / 1e9:.1f}", f"{fl / 5e14 * 1e3:.2f}", f"{fl / 2.5e14 * 1e3:.2f}"]
    if ms:
      row.update(ms=ms[i], tflops=fl / (ms[i] * 1e-3) / 1e12)
      cells += [f"{ms[i]:g}", f"{row['tflops']:.1f}"]
    else:
      cells += ["", ""]
    print("| " + " | ".join(cells) + " |", flush=True)
    rows.append(row)
  if args.out:
    with open(args.out, "w") as f:
      json.dump({"variant": args.variant, "dtype": args.dtype, "overrides": overrides,
                 "jax": jax.__version__, "rows": rows}, f, indent=1)


if __name__ == "__main__":
  main()
