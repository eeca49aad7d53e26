"""An env's reset and 50-step scan (bench_env's programs) compiled for an H100 on a machine without
a GPU, timed: how long a GPU row's compiles take, offline. Uses hlo_offline.py's target config and
jax's CUDA plugin in its own environment (see hlo_offline.py):

    JAX_SKIP_CUDA_CONSTRAINTS_CHECK=1 JAX_PLATFORMS=cpu PYTHONPATH=. /tmp/cuvenv/bin/python \\
        scripts/hlo_offline_env.py --task quadruped-walk --mode composite --batch 8192

Prints each phase's seconds (lowering, compile) as it ends. The compile skips autotuning (no
device); the fused renderer's Pallas kernel is lowered to Triton and compiled as on a GPU.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402

from mjx_infopower import envs  # noqa: E402
from scripts.bench_env import MODES, programs  # noqa: E402
from scripts.hlo_offline import on_h100  # noqa: E402


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--task", default="quadruped-walk")
  p.add_argument("--mode", default="composite", choices=MODES)
  p.add_argument("--batch", type=int, default=8192)
  p.add_argument("--steps", type=int, default=50)
  p.add_argument("--distractor", default="natural")
  args = p.parse_args(argv)
  on_gpu = on_h100()
  t = time.perf_counter()
  env = envs.make(args.task, image_size=64, action_repeat=2, shadows=True, render_impl="fused",
                  distractor=args.distractor if args.mode == "composite" else None)
  print(f"make {time.perf_counter() - t:.1f}s", flush=True)
  consts = on_gpu(env.constants())
  reset, run = programs(env, args.mode, args.batch, args.steps)

  def lower_and_compile(name, fn, *shapes):
    t = time.perf_counter()
    lowered = fn.lower(*shapes)
    print(f"{name} lowering {time.perf_counter() - t:.1f}s", flush=True)
    t = time.perf_counter()
    lowered.compile()
    print(f"{name} compile {time.perf_counter() - t:.1f}s", flush=True)
    return on_gpu(lowered.out_info)

  keys = on_gpu(jax.eval_shape(lambda: jax.random.split(jax.random.PRNGKey(0), args.batch)))
  state = lower_and_compile("reset", reset, consts, keys)
  lower_and_compile("step", run, consts, state, on_gpu(jax.eval_shape(lambda: jax.random.PRNGKey(1))))

if __name__ == "__main__":
  main()
