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
from jax.experimental import topologies  # noqa: E402

from mjx_infopower import envs  # noqa: E402
from scripts.hlo_offline import H100  # noqa: E402


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--task", default="quadruped-walk")
  p.add_argument("--mode", default="composite", choices=["physics", "render", "composite"])
  p.add_argument("--batch", type=int, default=8192)
  p.add_argument("--steps", type=int, default=50)
  p.add_argument("--distractor", default="natural")
  args = p.parse_args(argv)
  topo = topologies.get_topology_desc(platform="cuda", target_config=H100, topology="1x1x1")
  rep = jax.sharding.NamedSharding(topologies.make_mesh(topo, (1,), ("x",)), jax.sharding.PartitionSpec())
  on_gpu = lambda t: jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=rep), t)
  t = time.perf_counter()
  env = envs.make(args.task, image_size=64, action_repeat=2, shadows=True, render_impl="fused",
                  distractor=args.distractor if args.mode == "composite" else None)
  print(f"make {time.perf_counter() - t:.1f}s", flush=True)
  consts = env.constants()
  cs = on_gpu(jax.eval_shape(lambda: consts))
  key = lambda *shape: jax.ShapeDtypeStruct((*shape, 2), jax.numpy.uint32, sharding=rep)

  def run(c, s, rng):   # bench_env.prepare_ours's program
    e = env.with_constants(c)

    def one(s, a):
      if args.mode == "physics":
        return e.physics_step(s, a)
      if args.mode == "render":
        s = e.physics_step(s, a)
        return s.replace(obs=e.renderer.render(s.data)["rgb"])
      return e.step(s, a)

    acts = jax.random.uniform(rng, (args.steps, args.batch, e.action_size), minval=-1, maxval=1)
    s, _ = jax.lax.scan(lambda s, a: (jax.vmap(one)(s, a), None), s, acts)
    return s, s.obs

  reset = jax.jit(jax.vmap(lambda c, k: env.with_constants(c).reset(k), in_axes=(None, 0)))
  for name, fn, shapes in [("reset", reset, lambda: (cs, key(args.batch))),
                           ("step", jax.jit(run, donate_argnums=1), lambda: (cs, state, key()))]:
    t = time.perf_counter()
    lowered = fn.lower(*shapes())
    print(f"{name} lowering {time.perf_counter() - t:.1f}s", flush=True)
    t = time.perf_counter()
    lowered.compile()
    print(f"{name} compile {time.perf_counter() - t:.1f}s", flush=True)
    if name == "reset":
      state = on_gpu(lowered.out_info)


if __name__ == "__main__":
  main()
