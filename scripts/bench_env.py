"""Benchmark: agent steps (frames) per second of the pixel envs, and of today's CPU pipeline.

One agent step = action_repeat physics control steps + one image_size^2 frame. Measured, for each
task and batch size (vmapped envs, `--steps` agent steps in one jitted `lax.scan`, timed with
`block_until_ready`, compile time reported separately):
  physics    `env.physics_step` (no frame)
  +render    physics + our JAX renderer's frame
  +composite physics + render + distractor compositing (`env.step` with `--distractor`)
Side by side, in the same run, on the CPU, one env per process (what users run today):
  dm_control physics, + MuJoCo's OpenGL renderer (`physics.render`, rgb + segmentation), + NumPy
  compositing of a background video frame where the segmentation is background;
and Playground's vision cartpole with MJX's Warp renderer where it works (reported if not).

    python scripts/bench_env.py --batch-sizes 1,64,256 --out results.json           # CPU
    python scripts/bench_env.py --batch-sizes 1,64,1024,8192 --out results.json     # GPU
    ... --compile-workers 4    # 4 rows' programs compile at once (threads), then are timed in turn
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures
import json
import os
import platform
import shutil
import subprocess
import sys
import time
import traceback

from mjx_infopower import outputs  # light (argparse, os); the envs are imported inside the functions

DEFAULT_TASKS = "cartpole-balance_sparse,walker-walk,cheetah-run,quadruped-walk"


MODES = ("physics", "render", "composite")


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--tasks", default=DEFAULT_TASKS)
  p.add_argument("--batch-sizes", default="1,64,1024,8192", help="comma separated (CPU: up to 256)")
  p.add_argument("--modes", default=",".join(MODES))
  p.add_argument("--steps", type=int, default=50, help="agent steps per timed call")
  p.add_argument("--repeats", type=int, default=3, help="timed calls; the best is reported")
  p.add_argument("--image-size", type=int, default=64)
  p.add_argument("--action-repeat", type=int, default=2)
  p.add_argument("--distractor", default="procedural", help="distractor kind for +composite")
  p.add_argument("--dm-control-steps", type=int, default=200, help="agent steps for the CPU baseline (0: skip)")
  p.add_argument("--warp-steps", type=int, default=50, help="agent steps for Playground+Warp (0: skip)")
  p.add_argument("--mujoco-gl", default=os.environ.get("MUJOCO_GL") or ("egl" if shutil.which("nvidia-smi") else "osmesa"))
  p.add_argument("--shadows", type=int, default=1, help="1: renderer shadow rays (default), 0: none")
  p.add_argument("--render-impl", default="xla", choices=["xla", "pallas", "fused", "fused-rolled"],
                 help="envs.make(render_impl=...): pallas = ray kernels, fused = whole-frame "
                      "kernel (GPU), fused-rolled = that kernel with rolled loops over primitives "
                      "(render_kernel_unroll=False)")
  p.add_argument("--compile-workers", type=int, default=1,
                 help="rows whose programs compile at once (threads), then are timed one by one "
                      "with no compile running; 1 (default): each row compiles just before it is "
                      "timed. With N > 1 each row's compile_s shares the host's cores with N - 1 others")
  p.add_argument("--out", default="results.json")
  outputs.add_overwrite_flag(p)
  args = p.parse_args(argv)
  if args.compile_workers < 1:
    p.error(f"--compile-workers must be >= 1, got {args.compile_workers}")
  bad = [m for m in args.modes.split(",") if m and m not in MODES]
  if bad:
    p.error(f"unknown --modes {bad}; choose from {list(MODES)}")
  outputs.check_new(p, args, args.out)
  return args


def machine() -> dict:
  info = {"platform": platform.platform(), "python": platform.python_version()}
  try:
    info["cpu"] = next(l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name"))
    info["cpu_count"] = os.cpu_count()
  except (OSError, StopIteration):
    pass
  if shutil.which("nvidia-smi"):
    try:
      info["gpu"] = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                                   capture_output=True, text=True, timeout=20).stdout.strip()
    except (OSError, subprocess.SubprocessError):
      pass
  return info


# ---- ours ----------------------------------------------------------------------------------------

def render_options(impl: str) -> dict:
  """envs.make's renderer keywords for --render-impl."""
  if impl == "fused-rolled":
    return {"render_impl": "fused", "render_kernel_unroll": False}
  return {"render_impl": impl}


def timed_compile(lowered, what: str | None = None):
  """(compiled, seconds); with `what`, says so on stderr as it ends (a row cut by a time limit
  then still says where its time went). Also bench_agent's rows' compile."""
  t0 = time.perf_counter()
  compiled = lowered.compile()
  dt = time.perf_counter() - t0
  if what is not None:
    print(f"    {what}: compiled in {dt:.1f}s", file=sys.stderr, flush=True)
  return compiled, dt


def programs(env, mode: str, batch: int, steps: int):
  """(reset, run), jitted: the vmapped reset `(consts, keys[batch]) -> state` and the timed
  program `(consts, state, rng) -> (state, obs)`, `steps` agent steps of `mode` in one `lax.scan`
  (the state donated). Also compiled offline by scripts/hlo_offline_env.py."""
  import jax  # pylint: disable=g-import-not-at-top

  def run(consts, state, rng):
    e = env.with_constants(consts)

    def one(s, a):
      if mode == "physics":
        return e.physics_step(s, a)
      if mode == "render":
        s = e.physics_step(s, a)
        return s.replace(obs=e.renderer.render(s.data)["rgb"])
      return e.step(s, a)

    actions = jax.random.uniform(rng, (steps, batch, e.action_size), minval=-1, maxval=1)
    state, _ = jax.lax.scan(lambda s, a: (jax.vmap(one)(s, a), None), state, actions)
    return state, state.obs

  reset = jax.jit(jax.vmap(lambda c, k: env.with_constants(c).reset(k), in_axes=(None, 0)))
  return reset, jax.jit(run, donate_argnums=1)


def prepare_ours(task: str, batch: int, mode: str, args, pool, resets: dict) -> dict:
  """One row's programs, traced and lowered here and handed to `pool` to compile: the env step
  scan and, unless `resets` has it, the reset program. `resets` keeps one reset per (task, batch,
  composited?), so the physics and render rows of a batch size share it: it renders the first
  frame, which on a GPU is the fused kernel's compile, 20-40 s. Returns what `measure_ours` needs."""
  import jax  # pylint: disable=g-import-not-at-top
  from mjx_infopower import envs  # pylint: disable=g-import-not-at-top
  t0 = time.perf_counter()
  env = envs.make(task, image_size=args.image_size, action_repeat=args.action_repeat,
                  distractor=args.distractor if mode == "composite" else None,
                  shadows=bool(args.shadows), **render_options(args.render_impl))
  # natural distractors: the first make of a task on a machine records its agent-behind-agent
  # videos (compiles the task's step and renderer; quadruped 72 s on a 2-core CPU), then reads
  # them from the disk cache (0.2 s)
  make_s = time.perf_counter() - t0
  print(f"    {task} {mode} B={batch}: env made in {make_s:.1f}s", file=sys.stderr, flush=True)

  # the distractor videos are an argument of the program, as in the training program (a constant
  # compiled into it costs seconds of compile: docs/PERF_NOTES.md, sixteenth session)
  consts = env.constants()
  reset, run = programs(env, mode, batch, args.steps)
  key = (task, batch, mode == "composite")
  if key not in resets:
    lowered = reset.lower(consts, jax.random.split(jax.random.PRNGKey(0), batch))
    resets[key] = {"compiled": pool.submit(timed_compile, lowered, f"{task} {mode} B={batch} reset"),
                   "shape": lowered.out_info, "state": None}
  run_lowered = run.lower(consts, resets[key]["shape"], jax.random.PRNGKey(1))
  return {"task": task, "batch": batch, "mode": mode, "consts": consts, "reset": resets[key], "make_s": make_s,
          "compiled": pool.submit(timed_compile, run_lowered, f"{task} {mode} B={batch} step")}


def measure_ours(p: dict, args) -> dict:
  """Times one prepared row (waiting for its compiles): `--repeats` calls after a warm-up."""
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  task, batch, mode, consts, reset = p["task"], p["batch"], p["mode"], p["consts"], p["reset"]
  t0 = time.perf_counter()
  if reset["state"] is None:
    reset_c, _ = reset["compiled"].result()
    reset["state"] = jax.block_until_ready(reset_c(consts, jax.random.split(jax.random.PRNGKey(0), batch)))
  # a copy: the timed program donates its state
  state = jax.block_until_ready(jax.tree.map(jnp.copy, reset["state"]))
  reset_s = time.perf_counter() - t0   # running it (its compile is done before a row is timed)
  run_c, compile_s = p["compiled"].result()
  compiled = lambda state, rng: run_c(consts, state, rng)
  state, _ = jax.block_until_ready(compiled(state, jax.random.PRNGKey(2)))  # warm-up
  best = float("inf")
  for r in range(args.repeats):
    t0 = time.perf_counter()
    state, last = jax.block_until_ready(compiled(state, jax.random.PRNGKey(3 + r)))
    best = min(best, time.perf_counter() - t0)
  del last
  return {"pipeline": "mjx_infopower", "task": task, "mode": mode, "batch": batch,
          "frames_per_s": batch * args.steps / best, "seconds_per_call": best,
          "compile_s": compile_s, "reset_compile_s": reset["compiled"].result()[1], "reset_s": reset_s,
          "make_s": p["make_s"],
          "compile_workers": args.compile_workers, "device": str(jax.devices()[0].platform)}


# ---- dm_control + OpenGL + NumPy (CPU, one env) ------------------------------------------------

def bench_dm_control(task: str, mode: str, args) -> dict:
  import numpy as np  # pylint: disable=g-import-not-at-top
  from dm_control import suite  # pylint: disable=g-import-not-at-top
  from mjx_infopower import envs  # pylint: disable=g-import-not-at-top
  domain, name = task.split("-")
  env = suite.load(domain, name, task_kwargs={"random": 0})
  physics, camera, S = env.physics, envs.TASKS[task].camera, args.image_size
  rng = np.random.default_rng(0)
  video = rng.integers(0, 256, (50, S, S, 3), dtype=np.uint8)  # a background clip in memory
  spec = env.action_spec()
  env.reset()

  def steps(n: int) -> float:
    t0 = time.perf_counter()
    for i in range(n):
      a = rng.uniform(spec.minimum, spec.maximum)
      for _ in range(args.action_repeat):
        ts = env.step(a)
        if ts.last():
          env.reset()
      if mode in ("render", "composite"):
        rgb = physics.render(S, S, camera_id=camera)
      if mode == "composite":
        seg = physics.render(S, S, camera_id=camera, segmentation=True)[..., 0]
        rgb = np.where((seg == -1)[..., None], video[i % len(video)], rgb)
    return time.perf_counter() - t0

  n = args.dm_control_steps
  warmup_s = steps(min(n, 5))  # untimed: the first render creates the OpenGL context
  dt = min(steps(n) for _ in range(args.repeats))  # best of N, as for the other pipelines
  return {"pipeline": "dm_control+OpenGL+NumPy", "task": task, "mode": mode, "batch": 1,
          "frames_per_s": n / dt, "seconds_per_call": dt, "compile_s": warmup_s,
          "device": f"cpu ({args.mujoco_gl})"}


# ---- Playground vision cartpole + MJX Warp renderer -----------------------------------------------

def bench_warp(batch: int, args) -> dict:
  import jax  # pylint: disable=g-import-not-at-top
  from mujoco_playground._src import dm_control_suite  # pylint: disable=g-import-not-at-top
  cfg = dm_control_suite.get_default_config("CartpoleBalance")
  cfg.vision = True
  cfg.vision_config.nworld = batch
  cfg.vision_config.cam_res = (args.image_size, args.image_size)
  env = dm_control_suite.load("CartpoleBalance", config=cfg, config_overrides={"impl": "warp"})

  def run(state, rng):
    actions = jax.random.uniform(rng, (args.warp_steps, batch, env.action_size), minval=-1, maxval=1)
    return jax.lax.scan(lambda s, a: (jax.vmap(env.step)(s, a), None), state, actions)[0]

  state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), batch))
  t0 = time.perf_counter()
  compiled = jax.jit(run).lower(state, jax.random.PRNGKey(1)).compile()
  compile_s = time.perf_counter() - t0
  state = jax.block_until_ready(compiled(state, jax.random.PRNGKey(2)))
  dt = float("inf")
  for r in range(args.repeats):  # best of N, as for the other pipelines
    t0 = time.perf_counter()
    state = jax.block_until_ready(compiled(state, jax.random.PRNGKey(3 + r)))
    dt = min(dt, time.perf_counter() - t0)
  return {"pipeline": "playground-vision+warp", "task": "cartpole-balance", "mode": "render", "batch": batch,
          "frames_per_s": batch * args.warp_steps / dt, "seconds_per_call": dt, "compile_s": compile_s,
          "device": str(jax.devices()[0].platform), "note": f"control dt {env.dt} s (Playground vision config), grey frame stack"}


def _guard(fn, *a, label: str):
  try:
    return fn(*a)
  except Exception as e:  # pylint: disable=broad-except  (a benchmark row reports its failure)
    print(f"  {label}: unavailable: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
    return {"label": label, "error": f"{type(e).__name__}: {e}", "trace": traceback.format_exc(limit=3)}


def main(argv=None) -> int:
  args = parse_args(argv)
  os.environ.setdefault("MUJOCO_GL", args.mujoco_gl)
  if args.mujoco_gl == "osmesa":
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
  tasks = [t for t in args.tasks.split(",") if t]
  batches = [int(b) for b in args.batch_sizes.split(",") if b]
  modes = [m for m in args.modes.split(",") if m]
  rows, failures, resets = [], [], {}
  mach = machine()

  def save():  # after every row, so an interrupted run keeps what it measured
    with open(args.out, "w") as fh:
      json.dump({"machine": mach, "args": vars(args), "rows": rows, "unavailable": failures}, fh, indent=1)

  # the rows in order; with --compile-workers N, N rows' programs are traced one after another,
  # then compiled together (threads: a gain where XLA compiles outside the GIL with cores to
  # spare), then the N rows are timed with no compile running; a dm_control row (a CPU
  # measurement) goes alone
  plan = []
  for task in tasks:
    for mode in modes:
      plan += [("ours", task, mode, batch) for batch in batches]
      if args.dm_control_steps:
        plan.append(("dm_control", task, mode, 1))
  pool = concurrent.futures.ThreadPoolExecutor(args.compile_workers)
  ahead = collections.deque()   # (kind, label, prepared row or its error), in plan order
  todo = collections.deque(plan)

  def prepare_next():
    kind, task, mode, batch = todo.popleft()
    label = f"{kind} {task} {mode}" + (f" B={batch}" if kind == "ours" else "")
    ahead.append((kind, label, _guard(prepare_ours, task, batch, mode, args, pool, resets, label=label)
                  if kind == "ours" else (task, mode)))

  while todo or ahead:
    if not ahead:
      prepare_next()
      while todo and len(ahead) < args.compile_workers and todo[0][0] == "ours" and ahead[-1][0] == "ours":
        prepare_next()
      concurrent.futures.wait([f for _, _, q in ahead if isinstance(q, dict) and "compiled" in q
                               for f in (q["compiled"], q["reset"]["compiled"])])
    kind, label, prep = ahead.popleft()
    if kind == "dm_control":
      r = _guard(bench_dm_control, *prep, args, label=label)
    elif "error" in prep:
      r = prep
    else:
      r = _guard(measure_ours, prep, args, label=label)
    (failures if "error" in r else rows).append(r)
    save()
    if "error" in r:
      continue
    if kind == "ours":
      print(f"  ours {r['task']:24s} {r['mode']:9s} B={r['batch']:5d} {r['frames_per_s']:12.0f} frames/s  "
            f"(compile {r['compile_s']:.1f}s, reset {r['reset_compile_s']:.1f}s)", flush=True)
    else:
      print(f"  dm_control {r['task']:18s} {r['mode']:9s} B=    1 {r['frames_per_s']:12.0f} frames/s", flush=True)
  pool.shutdown(wait=False, cancel_futures=True)
  if args.warp_steps:
    for batch in batches:
      r = _guard(bench_warp, batch, args, label=f"playground+warp B={batch}")
      (failures if "error" in r else rows).append(r)
      if "error" in r:
        break  # the same reason applies to every batch size

  print()
  print(f"{'pipeline':26s} {'task':24s} {'mode':9s} {'batch':>6s} {'frames/s':>12s} {'compile s':>10s}")
  for r in rows:
    print(f"{r['pipeline']:26s} {r['task']:24s} {r['mode']:9s} {r['batch']:6d} {r['frames_per_s']:12.0f} {r['compile_s']:10.1f}")
  for f in failures:
    print(f"{f['label']}: unavailable ({f['error'].splitlines()[0][:120]})")
  save()
  print(f"wrote {args.out}")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
