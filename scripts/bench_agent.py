"""Agent update throughput: updates/s of one jitted `agent.update` (model + dual + behaviour).

For each variant and compute dtype: one seed without vmap ("1*" in the table), then the update
vmapped over S seeds (each seed its own train state and batch). Each jitted call donates the train
state and runs one update, or `--inner` updates in a lax.scan as a training program would; timing
blocks on the result. On XLA:CPU a scan of updates runs ~7x slower per update than single calls
(measured: 2.7 s vs 0.36 s at B=4, T=8, 64x64), so the default is --inner 1. Prints a table and
writes JSON (--out).

Paper sizes (the GPU targets: infopower-nwj >= 100 updates/s at one seed, >= 400 seed-updates/s
at 8-16 seeds):
  python scripts/bench_agent.py --batch 50 --length 50 --horizon 15 --image 64 --seeds 1,4,8,16
CPU smoke:
  python scripts/bench_agent.py --batch 4 --length 8 --seeds 1 --variants infopower-nwj --iters 3
"""

from __future__ import annotations

import argparse
import concurrent.futures
import itertools
import json
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from mjx_infopower import agents  # noqa: E402
from mjx_infopower import outputs  # noqa: E402
from mjx_infopower.agents import config as agents_config  # noqa: E402
from scripts.bench_env import timed_compile  # noqa: E402


def random_batch(rng, seeds, batch, length, image, action_size):
  """Random uint8 frames, actions, rewards, episode starts at t = 0; leading [S] if seeds."""
  lead = (seeds,) if seeds else ()
  k_obs, k_act, k_rew = jax.random.split(rng, 3)
  first = jnp.zeros(lead + (batch, length), bool).at[..., 0].set(True)
  return {
      "obs": jax.random.randint(k_obs, lead + (batch, length, image, image, 3), 0, 256, jnp.uint8),
      "action": jax.random.uniform(k_act, lead + (batch, length, action_size), minval=-1, maxval=1),
      "reward": jax.random.normal(k_rew, lead + (batch, length)),
      "first": first,
  }


def make_runner(agent, seeds, inner):
  """jit of one update (inner == 1) or of a lax.scan of `inner` updates, vmapped over seeds when
  seeds > 0; the train state is donated."""
  def run(ts, batch, rng):
    if inner == 1:
      ts, metrics = agent.update(ts, batch, rng)
      return ts, metrics["loss/model"]

    def body(ts, key):
      ts, metrics = agent.update(ts, batch, key)
      return ts, metrics["loss/model"]
    return jax.lax.scan(body, ts, jax.random.split(rng, inner))
  if seeds:
    return jax.jit(jax.vmap(run), donate_argnums=0), jax.jit(jax.vmap(agent.init))
  return jax.jit(run, donate_argnums=0), jax.jit(agent.init)


def update_flops(variant, args, overrides, seeds: int = 0) -> float:
  """FLOPs of one seed's update (of `seeds` vmapped seeds' when > 0) by XLA's cost analysis of the
  lowered (unoptimised) program, with the time and imagination scans fully unrolled (the analysis
  counts a loop body once, whatever its trip count). Lowering only: nothing is compiled or run."""
  unrolled = max(args.length, args.horizon)
  agent = agents.make(variant, (args.image, args.image, 3), args.action_size, horizon=args.horizon,
                      **dict(overrides, scan_unroll=unrolled))
  vm = jax.vmap if seeds else (lambda f: f)
  keys = jax.random.split(jax.random.PRNGKey(0), seeds) if seeds else jax.random.PRNGKey(0)
  ts = jax.eval_shape(vm(agent.init), keys)
  batch = jax.eval_shape(lambda: random_batch(jax.random.PRNGKey(1), seeds, args.batch, args.length,
                                              args.image, args.action_size))
  cost = jax.jit(vm(agent.update)).lower(ts, batch, keys).cost_analysis()
  cost = cost[0] if isinstance(cost, (list, tuple)) else cost
  return float((cost or {}).get("flops", float("nan")))   # None on some backends (jax 0.11 CUDA)


def prepare_one(variant, dtype, seeds, args, overrides, pool):
  """One row's agent, train state and batch, its update traced and lowered here and handed to
  `pool` to compile (several rows' compiles run at once with --compile-workers N > 1)."""
  agent = agents.make(variant, (args.image, args.image, 3), args.action_size,
                      compute_dtype=dtype, horizon=args.horizon, scan_unroll=args.unroll,
                      **overrides)
  run, init = make_runner(agent, seeds, args.inner)
  rng = jax.random.PRNGKey(0)
  keys = jax.random.split(rng, seeds) if seeds else rng
  ts = init(keys)
  batch = random_batch(jax.random.PRNGKey(1), seeds, args.batch, args.length, args.image,
                       args.action_size)
  step_keys = lambda i: (jax.random.split(jax.random.PRNGKey(2 + i), seeds) if seeds
                         else jax.random.PRNGKey(2 + i))
  t0 = time.perf_counter()
  lowered = run.lower(ts, batch, step_keys(0))
  return {"variant": variant, "dtype": dtype, "seeds": seeds, "ts": ts, "batch": batch,
          "step_keys": step_keys, "lower_s": time.perf_counter() - t0,
          "compiled": pool.submit(timed_compile, lowered)}


def measure_one(prep, args):
  """The row of a prepared update: waits for its compile, then one call, --warmup calls and
  --iters timed calls (the train state donated and threaded on)."""
  run, compile_s = prep["compiled"].result()
  ts, batch, step_keys, seeds = prep["ts"], prep["batch"], prep["step_keys"], prep["seeds"]
  t0 = time.perf_counter()
  ts, loss = run(ts, batch, step_keys(0))
  jax.block_until_ready((ts, loss))
  first_s = time.perf_counter() - t0
  for i in range(args.warmup):
    ts, loss = run(ts, batch, step_keys(1 + i))
  jax.block_until_ready((ts, loss))
  t0 = time.perf_counter()
  for i in range(args.iters):
    ts, loss = run(ts, batch, step_keys(100 + i))
  jax.block_until_ready((ts, loss))
  secs = time.perf_counter() - t0
  ups = args.iters * args.inner / secs
  # compile_s: trace + lower + compile + the first call, as before --compile-workers (with N > 1
  # each compile shares the host's cores with the others of its group)
  return {"variant": prep["variant"], "dtype": prep["dtype"], "seeds": max(seeds, 1),
          "vmapped": bool(seeds), "updates_per_s": ups, "seed_updates_per_s": ups * max(seeds, 1),
          "ms_per_update": 1e3 / ups, "compile_s": prep["lower_s"] + compile_s + first_s,
          "lower_s": prep["lower_s"], "xla_compile_s": compile_s,
          "compile_workers": args.compile_workers,
          "final_loss_finite": bool(jnp.all(jnp.isfinite(loss)))}


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--variants", default=",".join(agents.VARIANTS),
                 help="comma-separated names from agents.VARIANTS")
  p.add_argument("--dtypes", default="float32,bfloat16")
  p.add_argument("--seeds", default="1,4,8,16", help="vmapped seed counts (0 skips vmap)")
  p.add_argument("--no-single", action="store_true", help="skip the un-vmapped one-seed run")
  p.add_argument("--batch", type=int, default=50)
  p.add_argument("--length", type=int, default=50)
  p.add_argument("--horizon", type=int, default=15)
  p.add_argument("--image", type=int, default=64)
  p.add_argument("--action-size", type=int, default=6)
  p.add_argument("--inner", type=int, default=1, help="updates per jitted call (>1: lax.scan)")
  p.add_argument("--unroll", type=int, default=1, help="AgentConfig.scan_unroll")
  p.add_argument("--hoist", default="0", help="comma-separated AgentConfig.hoist_scan_grads values "
                 "(0/1): the scans' Dense weight gradients per step (0) or after the loop (1)")
  p.add_argument("--value-once", default="1", help="comma-separated AgentConfig.value_once values "
                 "(0/1): the value net's two forwards on the imagined states (0, Dreamer's) or one (1)")
  p.add_argument("--trim", default="1", help="comma-separated AgentConfig.trim_last_reward values "
                 "(0/1): the imagined reward and bonus on states 1..H (0, Dreamer's) or 1..H-1 (1)")
  p.add_argument("--align", default="auto", help="comma-separated AgentConfig.dense_align values: "
                 "the MLPs at widths rounded up to a multiple of it (0: the paper's widths as they "
                 "are; auto: the default's choice here, 64 on a GPU)")
  p.add_argument("--conv-in-align", default="auto", help="comma-separated AgentConfig.conv_in_align "
                 "values: the seedloop encoder's input channels padded to a multiple of it (0: off; "
                 "auto: the default's choice here, 8 on a GPU in bfloat16)")
  p.add_argument("--dw-chunks", default="1", help="comma-separated AgentConfig.dw_chunks values "
                 "(integers >= 1): each padded MLP layer's and hoisted scan's weight gradient as up "
                 "to this many row blocks' batched GEMM, summed (1: one GEMM)")
  p.add_argument("--iters", type=int, default=20, help="timed calls")
  p.add_argument("--warmup", type=int, default=1)
  p.add_argument("--small", action="store_true", help="agents.DEBUG_OVERRIDES network sizes")
  p.add_argument("--conv-impl", default="auto",
                 help="comma-separated AgentConfig.conv_impl values (auto: the default's choice here)")
  p.add_argument("--no-flops", action="store_true",
                 help="skip the FLOP count per update (XLA's cost analysis, lowering only)")
  p.add_argument("--compile-workers", type=int, default=1,
                 help="rows whose updates compile at once (threads), then are timed one by one with "
                      "no compile running; 1 (default): each row compiles just before it is timed")
  p.add_argument("--out", default="results.json")
  outputs.add_overwrite_flag(p)
  args = p.parse_args(argv)
  if args.compile_workers < 1:
    p.error(f"--compile-workers must be >= 1, got {args.compile_workers}")
  outputs.check_new(p, args, args.out)
  def switches(flag, text):   # "0,1" -> [False, True]
    values = text.split(",")
    if any(v not in ("0", "1") for v in values):
      p.error(f"{flag} takes comma-separated 0 / 1, got {text!r}")
    return [v == "1" for v in values]
  hoists = switches("--hoist", args.hoist)
  onces = switches("--value-once", args.value_once)
  trims = switches("--trim", args.trim)
  def integers(flag, text, low, auto=False):   # "1,4" -> [1, 4]; with auto, "auto" -> AUTO
    try:
      values = [agents_config.AUTO if auto and a.strip() == "auto" else int(a)
                for a in text.split(",")]
      if any(a < low and not (auto and a == agents_config.AUTO) for a in values):
        raise ValueError
    except ValueError:
      p.error(f"{flag} takes comma-separated integers >= {low}" + (" or 'auto'" if auto else "")
              + f", got {text!r}")
    return values
  aligns = integers("--align", args.align, 0, auto=True)
  conv_aligns = integers("--conv-in-align", args.conv_in_align, 0, auto=True)
  chunks = integers("--dw-chunks", args.dw_chunks, 1)

  overrides = dict(agents.DEBUG_OVERRIDES) if args.small else {}
  overrides.pop("horizon", None)
  seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
  configs = ([] if args.no_single else [0]) + [s for s in seeds if s > 0]
  device = jax.devices()[0]
  print(f"device: {device.device_kind} ({device.platform}), jax {jax.__version__}, "
        f"B={args.batch} T={args.length} H={args.horizon} {args.image}x{args.image}, "
        f"{args.inner} updates per call")
  header = f"{'variant':32s} {'dtype':9s} {'seeds':>6s} {'upd/s':>9s} {'seed-upd/s':>11s} " \
           f"{'ms/upd':>8s} {'compile s':>9s} {'TFLOP/s':>8s}"
  print(header + "\n" + "-" * len(header))
  meta = {"device": device.device_kind, "platform": device.platform, "jax": jax.__version__,
          "host": platform.processor() or platform.machine(), "args": vars(args),
          "xla_flags": os.environ.get("XLA_FLAGS", "")}
  rows = []
  flops = {}   # variant + the row's options (its label's suffixes) -> FLOPs per seed-update
  meta["flops_per_seed_update"] = flops   # filled in as the rows come (the JSON is rewritten)
  grid = list(itertools.product(args.variants.split(","), args.conv_impl.split(","),
                                args.dtypes.split(","), hoists, onces, trims, aligns,
                                conv_aligns, chunks, configs))
  pool = concurrent.futures.ThreadPoolExecutor(args.compile_workers)

  def prepare(cell):
    variant, impl, dtype, hoist, once, trim, align, calign, chunk, s = cell
    return prepare_one(variant, dtype, s, args, dict(overrides, conv_impl=impl, hoist_scan_grads=hoist,
                                                     value_once=once, trim_last_reward=trim,
                                                     dense_align=align, conv_in_align=calign,
                                                     dw_chunks=chunk), pool)

  # groups of --compile-workers rows: traced one after another, compiled together, then timed
  # one by one once every compile of the group has ended (no compile runs during a timing)
  groups = [grid[i:i + args.compile_workers] for i in range(0, len(grid), args.compile_workers)]
  def timed_rows():
    for group in groups:
      preps = [prepare(cell) for cell in group]
      concurrent.futures.wait([q["compiled"] for q in preps])
      for cell, q in zip(group, preps):
        yield cell, measure_one(q, args)
        q.clear()   # this row's state and batch freed before the next row runs

  for (variant, impl, dtype, hoist, once, trim, align, calign, chunk, s), r in timed_rows():
    align = agents_config.resolve_dense_align(align)                 # what it ran at here
    calign = agents_config.resolve_conv_in_align(calign, dtype)
    r["hoist_scan_grads"], r["value_once"], r["trim_last_reward"] = hoist, once, trim
    r["dense_align"], r["conv_in_align"], r["dw_chunks"] = align, calign, chunk
    enc, dec = (agents_config.resolve_conv_impl(impl, part) for part in ("encoder", "decoder"))
    impl = enc if enc == dec or agents_config.load(variant).obs_bound != "ba" else f"{enc}/{dec}"
    r["conv_impl"] = impl   # the form(s) it resolved to here: encoder[/decoder]
    # :h = hoist_scan_grads, :v0 = value_once off, :t0 = trim_last_reward off, :aN = dense_align
    # N, :cN = conv_in_align N (as resolved here), :kN = dw_chunks N > 1
    options = ((":h" if hoist else "") + ("" if once else ":v0") + ("" if trim else ":t0")
               + (f":a{align}" if align else "") + (f":c{calign}" if calign else "")
               + (f":k{chunk}" if chunk > 1 else ""))
    fkey = variant + options   # the count is the row's own options', whatever its conv form or dtype
    if not args.no_flops and fkey not in flops:
      flops[fkey] = update_flops(variant, args, dict(
          overrides, hoist_scan_grads=hoist, value_once=once, trim_last_reward=trim,
          dense_align=align, conv_in_align=calign, dw_chunks=chunk))
    r["flops_per_seed_update"] = flops.get(fkey, float("nan"))
    r["tflops_per_s"] = r["flops_per_seed_update"] * r["seed_updates_per_s"] / 1e12
    rows.append(r)
    tag = f"{r['seeds']}{'' if r['vmapped'] else '*'}"
    label = variant[:16] + ":" + impl[:12] + options
    print(f"{label:32s} {dtype:9s} {tag:>6s} {r['updates_per_s']:9.2f} "
          f"{r['seed_updates_per_s']:11.2f} {r['ms_per_update']:8.1f} {r['compile_s']:9.1f} "
          f"{r['tflops_per_s']:8.2f}", flush=True)
    with open(args.out, "w") as f:   # after every row: a run cut by a time limit keeps its rows
      json.dump({"meta": meta, "rows": rows}, f, indent=2)
  pool.shutdown()
  print("(* = one seed without vmap; TFLOP/s = XLA's FLOP count of one seed's update x seed-upd/s)")
  for variant, f in flops.items():
    print(f"{variant}: {f / 1e9:.1f} GFLOP per seed-update")
  print(f"wrote {args.out}")


if __name__ == "__main__":
  main()
