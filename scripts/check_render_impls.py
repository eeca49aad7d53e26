"""Which renderer is off, and by how much: frames of random states rendered by every impl on the
accelerator and by the XLA renderer on the host CPU (the reference CPU tests trust), compared
pairwise (segmentation mismatch, fraction of RGB values off by more than 1, largest difference).

    python scripts/check_render_impls.py --task walker-walk --frames 4 [--shadows 0]

`--task all-features` takes tests/test_kernels.py's model of every feature (camera 0). Each impl's
lowering and compile are timed and printed as they finish (flushed), so a call cut by its time
limit still says which compile was slow: in the twenty-sixth session the kernel test on that model
did not finish in ~220 s on an H100 (nor in 90 s on an H200 in the twenty-seventh). On this CPU
the XLA renderer of that model compiles in 4.2 s as loops (the CPU default) and 7.5 s vectorised
(the GPU's form), so the GPU's slow step is most likely Triton compiling the fused kernel with
every primitive inlined; `fused-rolled` times the rolled kernel beside it.

Written after the sixth session's H100 call: there the whole-frame kernel matched the GPU's XLA
renderer's segmentation exactly but 0.24% of RGB values differed by more than 1 (the CPU test
allows 0.1%). Candidates: Triton's approximate f32 division in the kernel, or TF32 in the XLA
renderer's ray-direction einsum on the GPU. The CPU column tells which side moved.
"""

import argparse
import json
import os
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from bench_env import render_options  # noqa: E402
from bench_render import posed_batch  # noqa: E402
from mjx_infopower import outputs  # noqa: E402
from mjx_infopower import render  # noqa: E402
from mjx_infopower.render import reference  # noqa: E402


def main():
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--task", default="walker-walk",
                 help="a task of envs.TASKS, or all-features (tests/test_kernels.py's model)")
  p.add_argument("--frames", type=int, default=4)
  p.add_argument("--shadows", type=int, default=1)
  p.add_argument("--impls", default="xla,pallas,fused",
                 help="comma-separated: xla, pallas, fused, fused-rolled (the fused kernel with "
                      "rolled loops over primitives: make_renderer(kernel_unroll=False))")
  p.add_argument("--out", default=None)
  outputs.add_overwrite_flag(p)
  args = p.parse_args()
  outputs.check_new(p, args, args.out)
  if args.task == "all-features":
    import mujoco  # pylint: disable=g-import-not-at-top
    from tests.test_kernels import _ALL_FEATURES  # pylint: disable=g-import-not-at-top
    m, camera = mujoco.MjModel.from_xml_string(_ALL_FEATURES), 0
  else:
    m = reference.load_model(args.task)
    camera = reference.TASK_CAMERAS[args.task.split("-")[0]]
  template, fields = posed_batch(m, args.frames, seed=11)
  accel = jax.devices()[0]
  try:
    cpu = jax.devices("cpu")[0]
  except RuntimeError:   # JAX_PLATFORMS without cpu (the twenty-seventh session's GPU call)
    cpu = None
    print("no CPU backend (JAX_PLATFORMS): the xla@cpu reference column is left out", flush=True)
  frames, times = {}, {}
  for impl in args.impls.split(","):
    # envs.make's render_* keywords are make_renderer's with a prefix
    kw = {k.removeprefix("render_"): v for k, v in render_options(impl).items()}
    r = render.make_renderer(m, camera=camera, cull=False, shadows=bool(args.shadows), **kw)
    fn = jax.jit(jax.vmap(lambda f, r=r: r.render(template.replace(**f))))
    t0 = time.perf_counter()
    lowered = fn.lower(fields)
    t1 = time.perf_counter()
    print(f"{impl}@{accel.platform}: lowered in {t1 - t0:.1f} s", flush=True)
    compiled = lowered.compile()
    t2 = time.perf_counter()
    print(f"{impl}@{accel.platform}: compiled in {t2 - t1:.1f} s", flush=True)
    frames[f"{impl}@{accel.platform}"] = jax.device_get(compiled(fields))
    times[f"{impl}@{accel.platform}"] = {"lower_s": t1 - t0, "compile_s": t2 - t1,
                                         "run_s": time.perf_counter() - t2}
    if impl == "xla" and accel.platform != "cpu":   # the same without TF32 in its matmuls
      with jax.default_matmul_precision("float32"):
        fn = jax.jit(jax.vmap(lambda f, r=r: r.render(template.replace(**f))))
        frames[f"xla-f32@{accel.platform}"] = jax.device_get(fn(fields))
  if accel.platform != "cpu" and cpu is not None:   # the reference on the host
    r = render.make_renderer(m, camera=camera, impl="xla", cull=False, shadows=bool(args.shadows),
                             loop=False)
    with jax.default_device(cpu):
      f_cpu = jax.device_put(fields, cpu)
      t_cpu = jax.device_put(template, cpu)
      fn = jax.jit(jax.vmap(lambda f: r.render(t_cpu.replace(**f))))
      frames["xla@cpu"] = jax.device_get(fn(f_cpu))
  names = list(frames)
  rows = []
  print(f"{args.task}, {args.frames} frames, shadows {bool(args.shadows)}, accelerator {accel.device_kind}")
  print(f"{'a':<20}{'b':<20}{'seg mismatch':>14}{'rgb off >1':>12}{'max':>6}{'mean':>9}")
  for i, a in enumerate(names):
    for b in names[i + 1:]:
      seg = float(np.mean(frames[a]["segmentation"] != frames[b]["segmentation"]))
      d = np.abs(frames[a]["rgb"].astype(int) - frames[b]["rgb"].astype(int))
      row = {"a": a, "b": b, "seg_mismatch": seg, "rgb_off_gt1": float(np.mean(d > 1)),
             "rgb_max": int(d.max()), "rgb_mean": float(d.mean())}
      rows.append(row)
      print(f"{a:<20}{b:<20}{seg:>14.5f}{row['rgb_off_gt1']:>12.5f}{row['rgb_max']:>6}"
            f"{row['rgb_mean']:>9.4f}")
  if args.out:
    with open(args.out, "w") as f:
      json.dump({"task": args.task, "device": accel.device_kind, "times": times, "rows": rows}, f,
                indent=1)


if __name__ == "__main__":
  main()
