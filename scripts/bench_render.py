"""Frames per second of the JAX renderer alone (jit(vmap(render)) on posed mjx.Data), CPU or GPU.

    PYTHONPATH=. .venv/bin/python scripts/bench_render.py --task walker-walk --batch 1 64 \
        --size 64 --out results.json

Prints a table (task, batch, shadows, fusion barriers, culling, impl, compile s, frames/s, ms per batch)
and writes it as JSON. On GPU try e.g. `--batch 1024 8192 --barriers both --cull both`.
States are random joint configurations posed by MuJoCo; the timing excludes physics.
"""

import argparse
import itertools
import json
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjx_infopower import outputs
from mjx_infopower import render
from mjx_infopower.render import reference

_POSE = ("xpos", "xmat", "subtree_com", "geom_xpos", "geom_xmat", "site_xpos", "site_xmat",
         "cam_xpos", "cam_xmat")


def posed_batch(m, batch, seed=0):
  """A template mjx.Data and a dict of pose fields [B, ...] of `batch` random states."""
  d = mujoco.MjData(m)
  states = reference.random_states(m, min(batch, 32), seed=seed, rollout_steps=5)
  fields = {k: [] for k in _POSE}
  for i in range(batch):
    d.qpos[:], d.qvel[:] = states[i % len(states)]
    mujoco.mj_forward(m, d)
    for k in _POSE:
      x = np.array(getattr(d, k), np.float32)
      fields[k].append(x.reshape(-1, 3, 3) if k.endswith("xmat") else x)
  return mjx.put_data(m, d, impl="jax"), {k: jnp.asarray(np.stack(v)) for k, v in fields.items()}


def bench(m, camera, batch, size, shadows, barriers, iters, cull=False, cull_tile=8, cull_k=2,
          impl="xla", loop=None):
  renderer = render.make_renderer(m, camera=camera, height=size, width=size, shadows=shadows,
                                  fusion_barriers=barriers, cull=cull, cull_tile=cull_tile,
                                  cull_k=cull_k, impl=impl, loop=loop)
  template, fields = posed_batch(m, batch)
  fn = jax.jit(jax.vmap(lambda f: renderer.render(template.replace(**f))))
  t0 = time.perf_counter()
  compiled = fn.lower(fields).compile()
  compile_s = time.perf_counter() - t0
  jax.block_until_ready(compiled(fields))
  t0 = time.perf_counter()
  for _ in range(iters):
    out = compiled(fields)
  jax.block_until_ready(out)
  dt = (time.perf_counter() - t0) / iters
  return {"batch": batch, "size": size, "shadows": shadows, "barriers": barriers, "impl": impl,
          "loop": loop,
          "cull": cull, "cull_tile": cull_tile, "cull_k": cull_k, "compile_s": compile_s,
          "fps": batch / dt, "ms_per_batch": 1e3 * dt}


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--task", default="walker-walk")
  p.add_argument("--batch", type=int, nargs="+", default=[1, 64])
  p.add_argument("--size", type=int, default=64)
  p.add_argument("--iters", type=int, default=5)
  p.add_argument("--shadows", choices=["on", "off", "both"], default="both")
  p.add_argument("--barriers", choices=["on", "off", "both"], default="on",
                 help="make_renderer(fusion_barriers=...)")
  p.add_argument("--cull", choices=["on", "off", "both"], default="both",
                 help="make_renderer(cull=...): screen-space culling of primitives per tile")
  p.add_argument("--cull-tile", type=int, nargs="+", default=[8], help="tile side(s) in pixels")
  p.add_argument("--cull-k", type=int, nargs="+", default=[2],
                 help="candidates per tile, type and chunk")
  p.add_argument("--impl", choices=["xla", "pallas", "fused", "both", "all"], default="xla",
                 help="make_renderer(impl=...): pallas = the ray kernels (kernels/raytrace.py), "
                      "fused = the whole-frame kernel (kernels/render_fused.py); no culling with "
                      "them; on CPU they run interpreted, i.e. slowly. both = xla + pallas, all = "
                      "all three")
  p.add_argument("--loop", choices=["auto", "on", "off", "both"], default="auto",
                 help="make_renderer(loop=...): ray passes as loops over primitives (auto: on for "
                      "XLA:CPU when not culling); only with --impl xla and culling off")
  p.add_argument("--out", default=None)
  outputs.add_overwrite_flag(p)
  args = p.parse_args()
  outputs.check_new(p, args, args.out)
  m = reference.load_model(args.task)
  camera = reference.TASK_CAMERAS[args.task.split("-")[0]]
  opts = {"on": [True], "off": [False], "both": [True, False]}
  shadow_opts, barrier_opts = opts[args.shadows], opts[args.barriers]
  # culling off has no tile / k; on: every tile x k combination
  cull_opts = [(False, 8, 2)] * (args.cull != "on") + [
      (True, t, k) for t, k in itertools.product(args.cull_tile, args.cull_k)] * (args.cull != "off")
  impls = {"both": ["xla", "pallas"], "all": ["xla", "pallas", "fused"]}.get(args.impl, [args.impl])
  loops = {"auto": [None], "on": [True], "off": [False], "both": [True, False]}[args.loop]
  # xla: every culling option, and with culling off every loop option; pallas: once (its own
  # passes, no culling, no loop)
  configs = [("xla", c, lp) for c in cull_opts for lp in (loops if not c[0] else [None])
             if "xla" in impls]
  configs += [(k, (False, 8, 2), None) for k in ("pallas", "fused")
              if k in impls and args.cull != "on"]
  if not configs:
    p.error(f"no configuration: --impl {args.impl} needs --cull off or both")
  rows = []
  print(f"device: {jax.devices()[0].device_kind}")
  print(f"{'task':<18}{'batch':>7}{'shadows':>9}{'barriers':>10}{'cull':>10}{'impl':>8}{'loop':>6}{'compile s':>11}"
        f"{'frames/s':>12}{'ms/batch':>10}")
  for barriers, shadows, (impl, (cull, tile, k), lp), b in itertools.product(
      barrier_opts, shadow_opts, configs, args.batch):
    cull_s = f"{tile}px/k{k}" if cull else "off"
    try:
      r = dict(task=args.task, device=jax.devices()[0].device_kind,
               **bench(m, camera, b, args.size, shadows, barriers, args.iters, cull, tile, k, impl, lp))
    except Exception as e:  # pylint: disable=broad-except  (a failed config must not lose the rest)
      print(f"{args.task:<18}{b:>7}{str(shadows):>9}{str(barriers):>10}{cull_s:>10}{impl:>8}  "
            f"FAILED: {type(e).__name__}: {str(e)[:300]}", flush=True)
      rows.append(dict(task=args.task, batch=b, shadows=shadows, barriers=barriers, impl=impl,
                       cull=cull, error=f"{type(e).__name__}: {e}"[:2000]))
      continue
    rows.append(r)
    print(f"{args.task:<18}{b:>7}{str(shadows):>9}{str(barriers):>10}{cull_s:>10}{impl:>8}"
          f"{str(lp):>6}{r['compile_s']:>11.1f}{r['fps']:>12.1f}{r['ms_per_batch']:>10.2f}", flush=True)
    if args.out:  # after every row: a run cut by a time limit keeps what it measured
      with open(args.out, "w") as f:
        json.dump(rows, f, indent=1)


if __name__ == "__main__":
  main()
