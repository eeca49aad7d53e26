"""Where one agent update spends its time: the update split into parts, each jitted and timed on
its own (vmapped over S seeds, or one seed without vmap), plus a device trace of the whole update
aggregated by the code region that issued each kernel.

    python scripts/profile_agent.py --variant infopower-nwj --seeds 0,4 --trace --out prof.json
    python scripts/profile_agent.py --small --batch 4 --length 8 --iters 2 --trace   # CPU smoke
    python scripts/profile_agent.py --hlo-kernels prof.hlo.txt   # kernels per region, offline

Parts (each includes its own backward pass):
  encoder   d/dparams sum(encoder(obs))            conv stack on B*T frames
  model     grad of world_model.model_loss         encoder + RSSM observe + heads + obs bound
  behavior  grad of behavior.behavior_loss         imagination from B*T states + returns
  update    agent.update                           all of the above + 3 Adam steps
The trace (--trace) is taken with jax.profiler over --trace-iters updates; device events are
summed by region: the innermost of the jax.named_scope names the agent code sets (world_model.py,
behavior.py, rssm.py) found in the kernel's op name, else the kernel name. Prints tables, writes
JSON (--out) and, with --trace, the raw trace under --trace-dir.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from mjx_infopower import agents  # noqa: E402
from mjx_infopower import outputs  # noqa: E402
from mjx_infopower.agents import behavior, world_model  # noqa: E402
from mjx_infopower.train import cli  # noqa: E402
from scripts.bench_agent import random_batch  # noqa: E402

# jax.named_scope names set in the agent code, innermost first wins when several match
REGIONS = ("encoder", "decoder", "obs_bound", "inverse", "reward_head", "observe", "imagine",
           "returns", "actor_value", "optimizer", "model_loss", "behavior")


def parts(agent):
  """{name: fn(ts, batch, rng) -> pytree} for one seed (vmap them for several)."""
  nets, cfg = agent.nets, agent.config

  def encoder(ts, batch, rng):
    f = lambda p: jnp.sum(nets.encoder.apply(p, batch["obs"]).astype(jnp.float32))
    return jax.grad(f)(ts.params["model"]["encoder"])

  def model(ts, batch, rng):
    g = jax.grad(world_model.model_loss, argnums=2, has_aux=True)
    grads, (post, _, _) = g(nets, cfg, ts.params["model"], ts.params["actor"], batch, ts.lam,
                            ts.c0, rng)
    return grads, post

  def behave(ts, batch, rng):
    # start states of the right shapes; their values do not change the cost
    B, T = batch["first"].shape
    start = {"deter": jnp.zeros((B * T, cfg.deter)), "stoch": jnp.zeros((B * T, cfg.stoch)),
             "mean": jnp.zeros((B * T, cfg.stoch)), "std": jnp.ones((B * T, cfg.stoch))}
    g = jax.grad(behavior.behavior_loss, argnums=(2, 3), has_aux=True)
    return g(nets, cfg, ts.params["actor"], ts.params["value"], ts.params["model"], start,
             ts.emp_weight, rng)[0]

  def update(ts, batch, rng):
    return agent.update(ts, batch, rng)

  return {"encoder": encoder, "model": model, "behavior": behave, "update": update}


def _jit(fn, seeds, donate):
  f = jax.vmap(fn) if seeds else fn
  return jax.jit(f, donate_argnums=(0,) if donate else ())


def time_part(fn, ts, batch, keys, iters, seeds, donate):
  f = _jit(fn, seeds, donate)
  t0 = time.perf_counter()
  compiled = f.lower(ts, batch, keys).compile()
  compile_s = time.perf_counter() - t0
  out = compiled(ts, batch, keys)
  if donate:
    ts = out[0]
  jax.block_until_ready(out)
  t0 = time.perf_counter()
  for _ in range(iters):
    out = compiled(ts, batch, keys)
    if donate:
      ts = out[0]
  jax.block_until_ready(out)
  return (time.perf_counter() - t0) / iters, compile_s, ts, compiled


def cost(compiled):
  """(GFLOP, GB accessed) per call from XLA's cost analysis of the compiled program (None where
  the backend gives none). An undercount for the scanned parts: it seems to count a while loop's
  body once, not once per trip (on XLA:CPU the whole --small update came out at its encoder's
  0.2 GFLOP). Good for loop-free parts (encoder) and for comparing two forms of one part."""
  try:
    c = compiled.cost_analysis()
    c = c[0] if isinstance(c, (list, tuple)) else c
    return c.get("flops", 0.0) / 1e9, c.get("bytes accessed", 0.0) / 1e9
  except Exception:  # pylint: disable=broad-except  (not every backend implements it)
    return None, None


def _region(text):
  """The innermost REGIONS name in an op_name path (None if there is none)."""
  best, best_pos = None, -1
  for r in REGIONS:   # scopes appear wrapped by transforms, e.g. "transpose(jvp(encoder))/mul"
    for m in re.finditer(r"(?<![\w])" + r + r"(?![\w])", text):
      if m.start() > best_pos:
        best, best_pos = r, m.start()
  return best


_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=.*?(?:calls=%?([\w.\-]+))?.*$")
# A computation's header: at column 0 (instructions are indented), ending with "{"; group 1 is
# "ENTRY " for the entry computation, group 2 the name. (Its types may hold "/*index=5*/".)
_HEADER = re.compile(r"^(ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$")
_OPNAME = re.compile(r'op_name="([^"]*)"')


def hlo_regions(hlo_text):
  """{instruction name: region} from optimised HLO text. A fusion without metadata of its own
  takes the most common region among its fused computation's instructions."""
  comp, by_comp, region, calls = None, collections.defaultdict(collections.Counter), {}, {}
  for line in hlo_text.splitlines():
    head = _HEADER.match(line)
    if head:
      comp = head.group(2)
      continue
    m = _INSTR.match(line)
    if not m:
      continue
    name = m.group(1)
    op = _OPNAME.search(line)
    r = _region(op.group(1)) if op else None
    if r:
      region[name] = r
      by_comp[comp][r] += 1
    c = re.search(r"(?:calls|to_apply)=%?([\w.\-]+)", line)
    if c:
      calls[name] = c.group(1)
  for name, callee in calls.items():
    if name not in region and by_comp.get(callee):
      region[name] = by_comp[callee].most_common(1)[0][0]
  return region


# Instructions that launch no kernel of their own (loops and calls are walked into instead).
_NO_KERNEL = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast", "after-all",
              "partition-id", "replica-id", "opt-barrier", "add-dependency", "fusion-done"}


def hlo_kernels(hlo_text):
  """Kernel launches per call of the optimised HLO's entry, by region: each top-level kernel
  instruction (a fusion, custom call, copy, ...) counted once per trip of the while loops around
  it (XLA's `known_trip_count`; 1 where it is unknown), an async fusion pair once. Offline reading
  of a saved `.hlo.txt` (`--hlo-kernels FILE`): a trace's event count, split by the code region
  that emitted each kernel, without the trace."""
  comps, entry, comp = collections.defaultdict(list), None, None
  for line in hlo_text.splitlines():
    head = _HEADER.match(line)
    if head:
      comp = head.group(2)
      entry = comp if head.group(1) else entry
    elif line.startswith("}"):
      comp = None
    elif comp is not None and " = " in line:
      comps[comp].append(line)

  regions = hlo_regions(hlo_text)

  def walk(name):   # kernels per run of computation `name`, by region
    counts = collections.Counter()
    for line in comps.get(name, ()):
      m = re.search(r" ([a-z][\w\-]*)\((?:%|\)|\d)", line[line.index(" = "):])
      op = m.group(1) if m else None
      if op == "while":
        n = re.search(r'"known_trip_count":\{"n":"(\d+)"', line)
        for key in ("body", "condition"):
          for r, k in walk(re.search(key + r"=%?([\w.\-]+)", line).group(1)).items():
            counts[r] += k * (int(n.group(1)) if n else 1)
      elif op == "conditional":   # one branch runs: count the largest
        branches = re.search(r"branch_computations=\{([^}]*)\}", line).group(1).split(",")
        counts.update(max((walk(b.strip().lstrip("%")) for b in branches),
                          key=lambda c: sum(c.values())))
      elif op == "call":
        counts.update(walk(re.search(r"to_apply=%?([\w.\-]+)", line).group(1)))
      elif op and op not in _NO_KERNEL:   # attributed as the trace summary does (hlo_regions)
        counts[regions.get(_INSTR.match(line).group(1), "other")] += 1
    return counts

  if entry is None:
    raise ValueError("no ENTRY computation in the HLO text")
  return dict(walk(entry).most_common())


def summarize_trace(trace_dir, regions, top=40):
  """Sum the newest trace's per-op events (those naming an `hlo_op`) by region."""
  files = sorted(glob.glob(os.path.join(trace_dir, "**", "*.json.gz"), recursive=True),
                 key=os.path.getmtime)
  if not files:
    return {"error": f"no *.json.gz trace under {trace_dir}"}
  with gzip.open(files[-1], "rt") as f:
    data = json.load(f)
  events = data["traceEvents"] if isinstance(data, dict) else data
  pname = {e["pid"]: e.get("args", {}).get("name", "") for e in events
           if e.get("ph") == "M" and e.get("name") == "process_name"}
  dev_pids = {p for p, n in pname.items() if "GPU" in n or "TPU" in n}
  by_region, by_kernel, n_region = collections.Counter(), collections.Counter(), collections.Counter()
  count, t_lo, t_hi, in_buffers = 0, float("inf"), 0.0, 0.0
  for e in events:
    args = e.get("args") or {}
    if e.get("ph") != "X" or "dur" not in e or "hlo_op" not in args:
      continue
    if dev_pids and e.get("pid") not in dev_pids:
      continue
    op = args["hlo_op"]
    if op.startswith(("while", "call", "conditional")):   # host-side wrappers of nested ops
      continue
    # XLA:GPU runs most kernels inside command buffers (CUDA graphs): the event's hlo_op is then
    # the buffer and its name the fusion; cuBLAS / cuDNN kernels fall back to the buffer's region
    region = regions.get(e["name"]) or regions.get(op, "other")
    by_region[region] += e["dur"]
    n_region[region] += 1
    in_buffers += e["dur"] if op.startswith("command_buffer") else 0.0
    by_kernel[f"{op} | {e['name']}"[:90]] += e["dur"]
    count += 1
    t_lo, t_hi = min(t_lo, e["ts"]), max(t_hi, e["ts"] + e["dur"])
  busy = sum(by_region.values())
  return {"file": files[-1], "processes": sorted(pname.values()), "events": count,
          "busy_us": busy, "span_us": (t_hi - t_lo) if count else 0.0,
          "by_region_us": dict(by_region.most_common()),
          "by_region_kernels": {r: n_region[r] for r, _ in by_region.most_common()},
          "in_command_buffers_us": in_buffers,
          "top_kernels_us": dict(by_kernel.most_common(top))}


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--variant", default="infopower-nwj")
  p.add_argument("--seeds", default="0,4", help="comma separated; 0 = one seed without vmap")
  p.add_argument("--dtypes", default="float32")
  p.add_argument("--conv-impl", default="patches")
  p.add_argument("--parts", default="encoder,model,behavior,update")
  p.add_argument("--batch", type=int, default=50)
  p.add_argument("--length", type=int, default=50)
  p.add_argument("--horizon", type=int, default=15)
  p.add_argument("--image", type=int, default=64)
  p.add_argument("--action-size", type=int, default=6)
  p.add_argument("--iters", type=int, default=10)
  p.add_argument("--small", action="store_true", help="agents.DEBUG_OVERRIDES network sizes")
  p.add_argument("--hlo-kernels", metavar="FILE", help="only count the kernel launches of a saved "
                 "optimised HLO (.hlo.txt, or .hlo.txt.gz) by region, loops' trip counts applied, and exit")
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="AgentConfig override, value parsed as JSON (e.g. --set scan_unroll=5)")
  p.add_argument("--trace", action="store_true", help="device trace of the update (last config)")
  p.add_argument("--trace-iters", type=int, default=3)
  p.add_argument("--trace-dir", default="/tmp/agent_trace")
  p.add_argument("--out", default="profile.json")
  outputs.add_overwrite_flag(p)
  args = p.parse_args(argv)
  if args.hlo_kernels:
    with (gzip.open if args.hlo_kernels.endswith(".gz") else open)(args.hlo_kernels, "rt") as f:
      kernels = hlo_kernels(f.read())
    print(f"{args.hlo_kernels}: {sum(kernels.values())} kernel launches per call")
    for r, k in kernels.items():
      print(f"  {r:14s} {k:7d}")
    return
  outputs.check_new(p, args, args.out, os.path.splitext(args.out)[0] + ".hlo.txt")

  overrides = dict(agents.DEBUG_OVERRIDES) if args.small else {}
  overrides["horizon"] = args.horizon
  overrides.update(cli.parse_overrides(args.set))
  dev = jax.devices()[0]
  print(f"device: {dev.device_kind} ({dev.platform}), jax {jax.__version__}, {args.variant} "
        f"B={args.batch} T={args.length} H={args.horizon} {args.image}x{args.image} {overrides}")
  print(f"{'dtype':9s} {'conv':8s} {'seeds':>5s} {'part':9s} {'ms/call':>9s} {'ms/seed':>8s} "
        f"{'compile s':>9s} {'GFLOP':>9s} {'GB':>8s}")
  rows, last = [], None
  out = {"meta": {"device": dev.device_kind, "platform": dev.platform, "jax": jax.__version__,
                  "args": vars(args), "xla_flags": os.environ.get("XLA_FLAGS", "")},
         "rows": rows}

  def save():   # after every row: a call cut by its time limit keeps what it measured
    with open(args.out, "w") as f:
      json.dump(out, f, indent=2)

  for dtype in args.dtypes.split(","):
    for impl in args.conv_impl.split(","):
      agent = agents.make(args.variant, (args.image, args.image, 3), args.action_size,
                          compute_dtype=dtype, conv_impl=impl, **overrides)
      for s in (int(x) for x in args.seeds.split(",")):
        init = jax.jit(jax.vmap(agent.init)) if s else jax.jit(agent.init)
        keys = jax.random.split(jax.random.PRNGKey(0), s) if s else jax.random.PRNGKey(0)
        ts = init(keys)
        batch = random_batch(jax.random.PRNGKey(1), s, args.batch, args.length, args.image,
                             args.action_size)
        step_keys = jax.random.split(jax.random.PRNGKey(2), s) if s else jax.random.PRNGKey(2)
        for name in args.parts.split(","):
          fn = parts(agent)[name]
          dt, comp, ts, compiled = time_part(fn, ts, batch, step_keys, args.iters, s,
                                             donate=(name == "update"))
          r = {"variant": args.variant, "dtype": dtype, "conv_impl": impl, "seeds": max(s, 1),
               "vmapped": bool(s), "part": name, "ms_per_call": 1e3 * dt,
               "ms_per_seed": 1e3 * dt / max(s, 1), "compile_s": comp}
          r["gflop"], r["gbytes"] = cost(compiled)
          rows.append(r)
          save()
          print(f"{dtype:9s} {impl:8s} {str(max(s, 1)) + ('' if s else '*'):>5s} {name:9s} "
                f"{r['ms_per_call']:9.2f} {r['ms_per_seed']:8.2f} {comp:9.1f} "
                f"{r['gflop'] or 0:9.1f} {r['gbytes'] or 0:8.1f}", flush=True)
          if name == "update":
            last = (compiled, ts, batch, step_keys, dtype, impl, s)
  if args.trace and last is not None:
    compiled, ts, batch, keys, dtype, impl, s = last
    with jax.profiler.trace(args.trace_dir, create_perfetto_trace=True):
      for _ in range(args.trace_iters):
        ts, m = compiled(ts, batch, keys)
      jax.block_until_ready((ts, m))
    hlo = compiled.as_text()
    with open(os.path.splitext(args.out)[0] + ".hlo.txt", "w") as f:   # for reading offline
      f.write(hlo)
    summ = summarize_trace(args.trace_dir, hlo_regions(hlo))
    summ.update({"dtype": dtype, "conv_impl": impl, "seeds": max(s, 1),
                 "updates": args.trace_iters})
    out["trace"] = summ
    if "error" in summ:
      print("trace:", summ["error"])
    else:
      n = args.trace_iters
      print(f"\ntrace ({dtype}, {impl}, {max(s, 1)} seeds, {n} updates): {summ['events']} device "
            f"events, busy {summ['busy_us'] / n / 1e3:.2f} ms/update of "
            f"{summ['span_us'] / n / 1e3:.2f} ms span (on CPU: summed over threads)")
      # kernels per update and their mean length: many short kernels (launch-bound) and a few
      # long ones (the work itself) call for different fixes
      for k, v in summ["by_region_us"].items():
        nk = summ["by_region_kernels"][k]
        print(f"  {k:14s} {v / n / 1e3:8.2f} ms/update  {100 * v / max(summ['busy_us'], 1):5.1f}%  "
              f"{nk / n:7.0f} kernels/update, {v / max(nk, 1):7.1f} us each")
      share = summ["in_command_buffers_us"] / max(summ["busy_us"], 1)
      if share > 0.25:   # the thirtieth session's 8-seed trace: 66% under no scope
        print(f"  {100 * share:.0f}% of the busy time ran inside command buffers (CUDA graphs), "
              "whose library kernels keep no scope; to attribute them, trace again with "
              "XLA_FLAGS=--xla_gpu_enable_command_buffer=")
      print("  top kernels:")
      for k, v in list(summ["top_kernels_us"].items())[:25]:
        print(f"    {v / n / 1e3:8.2f} ms  {k}")
  save()
  print(f"wrote {args.out}")


if __name__ == "__main__":
  main()
