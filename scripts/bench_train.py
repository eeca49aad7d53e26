"""Training throughput: collection (env steps/s) and updates (updates/s) timed apart, per seed count,
projected to wall-clock for 1M env steps under the paper's protocol (Algorithm 1: 7 prefill episodes,
then per 1000 env steps 100 updates + one 500-agent-step episode).

  python scripts/bench_train.py --task walker-walk --variant infopower-nwj --seeds 1 8 --out results.json
  python scripts/bench_train.py --preset debug --seeds 1 2 --repeats 1       # tiny, on CPU

Sizes are flags (TrainConfig fields via --set KEY=VALUE, e.g. --set batch_size=8). Compilation is
excluded (one warm-up call each); every timing blocks until ready. The projection includes the
evaluations (`eval_every`, `eval_episodes`; `--no-eval` leaves them out; with `--set
eval_in_stream=true` their episodes run inside `collect`, and each costs its start and finish). The paper reports about 4 hours
per seed per 1M env steps on one V100 (appendix, implementation details).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from mjx_infopower import outputs  # noqa: E402
from mjx_infopower.train import cli  # noqa: E402
from mjx_infopower.train import config as config_lib  # noqa: E402
from mjx_infopower.train import loop  # noqa: E402
from mjx_infopower.train import program  # noqa: E402
from mjx_infopower.train import sharding  # noqa: E402

PAPER_HOURS_PER_SEED = 4.0


def _time(fn, state, repeats, name, returns_state=True):
  """(state, median s, first-call s) of `fn(state)` over `repeats` calls after a warm-up call
  (compile + one run). `fn` returns (state, metrics), the state donated and threaded on; with
  `returns_state=False` (the eval program: all seeds' episodes + the metric) it leaves `state` as
  is. Each phase is printed as it ends: a walker program compiles for minutes on a GPU, and a call
  cut by its time limit would otherwise show nothing (the thirtieth session's one-seed run: 290 s,
  blank)."""
  times = []
  for _ in range(repeats + 1):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(state))
    times.append(time.perf_counter() - t0)
    state = out[0] if returns_state else state
  first, t = times[0], times[1:]
  print(f"  {name}: first call {first:.1f} s (compile + one run), median {np.median(t):.3f} s "
        f"over {len(t)}", flush=True)
  return state, float(np.median(t)), first


def bench(cfg, repeats, with_eval: bool = True, on_partial=None, compile_ahead: bool = False):
  """The row of `cfg`: each phase timed apart, projected to the whole run and to 1M env steps.
  `on_partial(row)`, if given, gets the row without the evaluation once updates and collection
  are timed (`evaluated` False, the projection without evaluations): the eval program compiles
  last, and a call cut by its limit then still keeps the two main phases (the forty-first
  session's one-seed H200 call ended in that compile with nothing written). `compile_ahead`: every
  program starts compiling at once, in threads (as `mjx-infopower train` does), and each phase's
  first call waits for its own; the timings still come from the calls after the first."""
  env, eval_env = program.make_env(cfg, program.collect_split(cfg)), program.make_env(cfg, "test")
  agent = program.make_agent(cfg, env)
  # the programs as `mjx-infopower train` builds them: the distractor videos an input, not a constant
  consts, ph = program.make_phases_with_constants(cfg, env, eval_env, agent)
  mesh = sharding.make_mesh(cfg.seeds)
  sh = sharding.seed_sharding(mesh)
  consts = sharding.replicate(consts, mesh)     # one copy shared by the three programs
  jit = lambda name, donate=False: sharding.jit_seeds_with_constants(ph[name], consts, mesh, donate=donate)
  init = jit("init")
  keys, hp = sharding.put(program.seed_keys(cfg), sh), sharding.put(program.per_seed_hparams(cfg), sh)
  progs = {"updates": jit("updates", donate=True), "collect": jit("collect", donate=True)}
  if with_eval and cfg.eval_in_stream:
    progs.update({f"eval_{k}": jit(f"eval_{k}", donate=True) for k in ("start", "drain", "finish")})
  elif with_eval:
    progs["eval"] = jit("eval")
  if compile_ahead:
    abstract = jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh, weak_type=s.weak_type),
                            jax.eval_shape(init, keys, hp))
    progs = {k: loop.compile_ahead(f, abstract) for k, f in progs.items()}
  state = init(keys, hp)
  print(f"seeds {cfg.seeds}, {cfg.task} {cfg.variant} {cfg.distractor}"
        f"{' (every program compiling at once)' if compile_ahead else ''}:", flush=True)
  state, t_upd, first_upd = _time(progs["updates"], state, repeats, "updates")
  state, t_col, first_col = _time(progs["collect"], state, repeats, "collect")
  row = lambda t_eval, first_eval, evaluated, t_drain=0.0: {**_row(
      cfg, env, mesh, t_upd, t_col, t_eval, first_upd, first_col, first_eval, evaluated, t_drain),
      "compile_ahead": compile_ahead}
  unevaluated = row(0.0, 0.0, False)
  if not with_eval:
    return unevaluated
  if on_partial is not None:
    on_partial(unevaluated)
  if cfg.eval_in_stream:
    t_eval, first_eval, t_drain = _time_stream_eval(progs, state, repeats)
    return row(t_eval, first_eval, True, t_drain)
  _, t_eval, first_eval = _time(progs["eval"], state, repeats, "eval", returns_state=False)
  return row(t_eval, first_eval, True)


def _time_stream_eval(programs, state, repeats):
  """eval_in_stream: (start + finish s per evaluation, their first calls' s, drain s). The
  episodes themselves run inside `collect` (timed with the eval envs in it); the drain, ticking the
  eval envs alone through a whole episode here, happens once, at the end of a run."""
  progs = {k: programs[f"eval_{k}"] for k in ("start", "drain", "finish")}
  times = {k: [] for k in progs}
  for _ in range(repeats + 1):
    for name, fn in progs.items():
      t0 = time.perf_counter()
      out = jax.block_until_ready(fn(state))
      times[name].append(time.perf_counter() - t0)
      state = out[0] if name == "finish" else out
  med = {k: float(np.median(v[1:])) for k, v in times.items()}
  print(f"  eval in the stream: start {med['start']:.3f} s, finish {med['finish']:.3f} s, drain "
        f"{med['drain']:.3f} s (medians of {repeats}; first calls "
        f"{sum(v[0] for v in times.values()):.1f} s)", flush=True)
  return med["start"] + med["finish"], times["start"][0] + times["finish"][0], med["drain"]


def _row(cfg, env, mesh, t_upd, t_col, t_eval, first_upd, first_col, first_eval, evaluated,
         t_drain=0.0):
  L = env.episode_length
  env_steps_it = cfg.env_steps_per_iteration(L)            # per seed
  iters = cfg.num_iterations(L)
  period = cfg.eval_period(L)
  evals = (1 + iters // period + (1 if iters % period else 0)) if evaluated else 0  # as loop.py
  # projection for the full run: prefill is collection at random actions (~ the same cost as
  # collect, a slight over-estimate), plus the evaluations (at 0, every eval_every env steps, end)
  # (streaming, collect_steps > 0: the prefill's ticks per env in units of one collection's)
  prefill = cfg.prefill_ticks(L) / cfg.collect_steps if cfg.streaming else cfg.prefill_rounds()
  total_s = iters * (t_upd + t_col) + prefill * t_col + evals * t_eval + t_drain
  return {
      "task": cfg.task, "variant": cfg.variant, "distractor": cfg.distractor, "seeds": cfg.seeds,
      "devices": int(mesh.devices.size), "platform": jax.devices()[0].platform,
      "device_kind": jax.devices()[0].device_kind,
      "collect_s_per_iteration": t_col, "updates_s_per_iteration": t_upd,
      "env_steps_per_s_per_seed": env_steps_it / t_col,
      "env_steps_per_s_total": env_steps_it * cfg.seeds / t_col,
      "updates_per_s_per_seed": cfg.updates_per_iter / t_upd,
      "updates_per_s_total": cfg.updates_per_iter * cfg.seeds / t_upd,
      "collect_fraction": t_col / (t_col + t_upd),
      "eval_s_per_call": t_eval, "evals": evals, "evaluated": evaluated,
      "eval_in_stream": cfg.eval_in_stream, "eval_drain_s": t_drain,
      "first_call_s": {"updates": first_upd, "collect": first_col, "eval": first_eval},
      "eval_fraction": (evals * t_eval + t_drain) / total_s,
      "env_steps": cfg.env_steps, "iterations": iters,
      "projected_minutes": total_s / 60,
      "projected_minutes_for_1M_env_steps": total_s / 60 * 1_000_000 / cfg.env_steps,
      "paper_minutes_per_seed_1M_V100": PAPER_HOURS_PER_SEED * 60,
  }


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--preset", default=None, choices=sorted(config_lib.PRESETS))
  p.add_argument("--task", default=None)
  p.add_argument("--variant", default=None)
  p.add_argument("--distractor", default=None)
  p.add_argument("--seeds", type=int, nargs="+", default=[1, 8])
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="any TrainConfig field (JSON value), e.g. batch_size=8")
  p.add_argument("--repeats", type=int, default=3)
  p.add_argument("--no-eval", action="store_true",
                 help="leave evaluation out of the projection (skips compiling the eval program)")
  p.add_argument("--compile-ahead", action="store_true",
                 help="start every program's compile at once, in threads (as `mjx-infopower "
                      "train` does); each phase's first call waits for its own: less wall time on "
                      "a many-core GPU host. The first phases' timed calls may overlap the later "
                      "programs' compiles (host cores shared; a GPU program hardly notices)")
  p.add_argument("--out", default="results.json")
  outputs.add_overwrite_flag(p)
  args = p.parse_args(argv)
  outputs.check_new(p, args, args.out)
  over = {k: v for k, v in (("task", args.task), ("variant", args.variant),
                            ("distractor", args.distractor)) if v is not None}
  over.update(cli.parse_overrides(args.set))
  rows = []

  def write(extra=()):   # after every seed count and phase: a run cut by a time limit keeps them
    with open(args.out, "w") as f:
      json.dump({"device": str(jax.devices()[0]), "results": rows + list(extra)}, f, indent=1)

  def partial(r):
    print(f"seeds {r['seeds']}: without evaluation {r['projected_minutes_for_1M_env_steps']:.1f} min "
          "per 1M env steps (the eval program next)", flush=True)
    write([r])

  for n in args.seeds:
    cfg = config_lib.load(args.preset, **{**over, "seeds": n})
    rows.append(bench(cfg, args.repeats, with_eval=not args.no_eval, on_partial=partial,
                      compile_ahead=args.compile_ahead))
    r = rows[-1]
    print(f"seeds {n}: collect {r['collect_s_per_iteration']:.3f}s/it, updates {r['updates_s_per_iteration']:.3f}s/it, "
          f"eval {r['eval_s_per_call']:.3f}s x {r['evals']}", flush=True)
    write()
  hdr = ("seeds", "dev", "env st/s/seed", "env st/s total", "upd/s/seed", "upd/s total", "collect %",
         "eval %", "min per 1M (proj.)", "paper min/seed/1M")
  print("| " + " | ".join(hdr) + " |\n|" + "---|" * len(hdr))
  for r in rows:
    print(f"| {r['seeds']} | {r['devices']} {r['platform']} | {r['env_steps_per_s_per_seed']:.1f} | "
          f"{r['env_steps_per_s_total']:.1f} | {r['updates_per_s_per_seed']:.2f} | {r['updates_per_s_total']:.2f} | "
          f"{100 * r['collect_fraction']:.0f} | {100 * r['eval_fraction']:.0f} | "
          f"{r['projected_minutes_for_1M_env_steps']:.1f} | "
          f"{r['paper_minutes_per_seed_1M_V100']:.0f} |")
  print(f"wrote {args.out}")


if __name__ == "__main__":
  main()
