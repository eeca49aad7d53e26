"""The thin host loop: builds the program, then only logs, evaluates, checkpoints and shows progress.

`run(cfg, logdir, resume=False)`:
1. refuses an existing non-empty logdir unless `resume`; on resume loads the newest complete
   checkpoint (config checked, restore done) *before* writing anything, then truncates
   metrics.jsonl (and TensorBoard, via purge_step) back to the checkpoint;
2. estimates device memory and refuses a seeds x capacity that cannot fit (memory.py);
3. runs `iteration_fn` vmapped over seeds and sharded over devices (sharding.py), evaluating every
   `eval_every` env steps (and before the first iteration), writing one metrics record per seed
   per iteration, an mp4 of seed 0's eval episode and the learning-curve PNG (`eval_in_stream`:
   starting each evaluation in the stream and writing its records when its episodes have ended,
   `_StreamEvals`);
4. checkpoints every `checkpoint_every` iterations and on exit; Ctrl-C / SIGTERM finish the
   current iteration, checkpoint and return (a second Ctrl-C aborts at once).
Metrics that measure wall-clock (`fps`, `time/...`) are the only ones that differ between an
uninterrupted run and a killed-and-resumed one.
"""

from __future__ import annotations

import atexit
import json
import math
import os
import signal
import threading
import time
from typing import Callable

import jax
import numpy as np

from mjx_infopower.train import checkpoint
from mjx_infopower.train import config as config_lib
from mjx_infopower.train import logs
from mjx_infopower.train import memory
from mjx_infopower.train import plots
from mjx_infopower.train import program
from mjx_infopower.train import progress
from mjx_infopower.train import sharding
from mjx_infopower.train import stream_eval

TIMING_KEYS = ("fps", "updates_per_s", "time/iteration_s")


class _StopFlag:
  """SIGINT / SIGTERM set a flag the loop checks between iterations; a second SIGINT aborts."""

  def __init__(self):
    self.stop = False
    self._old = {}

  def __enter__(self):
    for sig in (signal.SIGINT, signal.SIGTERM):
      try:
        self._old[sig] = signal.signal(sig, self._handle)
      except ValueError:  # not the main thread: leave signals alone
        pass
    return self

  def _handle(self, signum, frame):
    if self.stop and signum == signal.SIGINT:
      raise KeyboardInterrupt
    self.stop = True
    print(f"\n[train] signal {signum}: finishing this iteration, then checkpointing (Ctrl-C again aborts)", flush=True)

  def __exit__(self, *exc):
    for sig, old in self._old.items():
      signal.signal(sig, old)


def _write_config(logdir: str, cfg) -> None:
  """`<logdir>/config.json`, the resolved config, replaced atomically."""
  tmp = os.path.join(logdir, "config.json.tmp")
  with open(tmp, "w") as f:
    f.write(cfg.to_json())
  os.replace(tmp, os.path.join(logdir, "config.json"))


def _check_saved_config(logdir: str, cfg, capacity: int) -> None:
  """CheckpointError when `<logdir>/config.json` (a run that never checkpointed) is another config."""
  path = os.path.join(logdir, "config.json")
  if not os.path.exists(path):
    return
  try:
    with open(path) as f:
      saved = json.load(f)
  except (OSError, ValueError) as e:
    raise checkpoint.CheckpointError(f"{path} is unreadable: {e!r}") from e
  checkpoint.check_config({"config": saved, "capacity": capacity}, cfg, path, capacity)


def _prepare_logdir(logdir: str, resume: bool) -> None:
  if resume:
    if not os.path.isdir(logdir):
      raise FileNotFoundError(f"--resume: logdir {logdir} does not exist")
    return
  if os.path.isdir(logdir) and os.listdir(logdir):
    raise FileExistsError(f"logdir {logdir} already exists and is not empty; pass --resume to "
                          "continue that run, or choose another --logdir (nothing was overwritten)")


def _fmt_time(s: float) -> str:
  s = int(max(s, 0))
  return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def _records(cfg, env_steps, iteration, metrics: dict, extra: dict) -> list[dict]:
  """One JSON record per seed from host arrays with a leading seed axis."""
  out = []
  for i in range(cfg.seeds):
    rec = {"seed": cfg.seed + i, "env_steps": int(env_steps[i]), "iteration": int(iteration),
           "task": cfg.task, "variant": cfg.variant, "distractor": cfg.distractor}
    if cfg.per_seed:
      rec.update({f"hp/{k}": v[i] for k, v in cfg.per_seed.items()})
    rec.update({k: float(v[i]) for k, v in metrics.items()})
    if cfg.streaming and "train/return" in rec and math.isnan(rec["train/return"]):
      rec["train/return"] = None     # no episode ended in the iteration: missing (no TensorBoard point)
    rec.update(extra)
    out.append(rec)
  return out


def run(cfg: config_lib.TrainConfig, logdir: str, resume: bool = False,
        env_factory: Callable = program.make_env, agent_factory: Callable = program.make_agent) -> dict:
  """Trains `cfg.seeds` seeds as one program; returns the summary (also in summary.json)."""
  cfg.check()
  sharding.maybe_initialize_distributed(cfg)
  main = jax.process_index() == 0
  _prepare_logdir(logdir, resume)
  sharding.sync("mjx_infopower_logdir_checked")   # every process checks before the main one writes

  env = env_factory(cfg, program.collect_split(cfg))
  eval_env = env_factory(cfg, "test")
  agent = agent_factory(cfg, env)
  # the distractor videos enter the programs as an input, not as constants compiled into them
  consts, phases = program.make_phases_with_constants(cfg, env, eval_env, agent)
  init_fn, iteration_fn, eval_fn = phases["init"], phases["iteration"], phases["eval"]
  L = env.episode_length
  n_iter = cfg.num_iterations(L)
  eval_period = cfg.eval_period(L)

  mesh = sharding.make_mesh(cfg.seeds)
  n_dev = mesh.devices.size
  consts = sharding.replicate(consts, mesh)     # one copy on each device, shared by the programs
  init_v = sharding.jit_seeds_with_constants(init_fn, consts, mesh)
  iter_v = sharding.jit_seeds_with_constants(iteration_fn, consts, mesh, donate=True)
  eval_v = sharding.jit_seeds_with_constants(eval_fn, consts, mesh)
  sh = sharding.seed_sharding(mesh)
  in_stream = None
  if cfg.eval_in_stream:
    in_stream = _StreamEvals(cfg, {k: sharding.jit_seeds_with_constants(phases[k], consts, mesh, donate=True)
                                   for k in ("eval_start", "eval_finish", "eval_drain")},
                             cfg.episode_len(L), logdir, main)
  keys = sharding.put(program.seed_keys(cfg), sh)
  hp = sharding.put(program.per_seed_hparams(cfg), sh)

  # All seeds' state shapes, allocating nothing; the trace is reused when init_v runs below.
  shapes = jax.eval_shape(init_v, keys, hp)
  one_seed = jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape[1:], s.dtype), shapes)
  est = memory.estimate(cfg, one_seed, cfg.episode_len(L), n_dev, shared=consts)
  limit, source = memory.device_limit_bytes(cfg, num_devices=mesh.local_mesh.devices.size)
  total_dev = len(jax.devices())
  memory.check(cfg, est, limit, source, n_dev, total_dev)
  disk = checkpoint.disk_warning(logdir, est.state_bytes * cfg.seeds) if main else None
  if disk:
    print(disk, flush=True)

  compiled_gib: dict = {}

  def memory_check(name):   # XLA's exact figure, once the program has compiled, before it runs
    def check(exe):
      need = memory.check_compiled(cfg, est, exe, name, limit, source, n_dev, total_dev)
      if need is not None:
        compiled_gib[name] = need / memory.GiB
    return check
  abstract = jax.tree.map(
      lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh, weak_type=s.weak_type), shapes)
  purge = None
  if resume and not checkpoint.complete(logdir):
    # Stopped before its first checkpoint (e.g. killed during prefill / compile): the initial
    # state is a function of the config alone, so the run starts over from iteration 0 and
    # rewrites the records it had (the same values an uninterrupted run writes).
    _check_saved_config(logdir, cfg, cfg.capacity(L))
    if main:
      kept = logs.truncate_metrics(os.path.join(logdir, logs.METRICS_FILE), -1)
      print(f"[train] {logdir} has no complete checkpoint yet: starting the run over from "
            f"iteration 0 ({kept} metrics records kept)", flush=True)
    resume, purge = False, 0
  if resume:
    path, meta = checkpoint.latest(logdir)
    checkpoint.check_config(meta, cfg, path, cfg.capacity(L))
    warning = checkpoint.flags_warning(meta, os.environ.get("XLA_FLAGS", ""))
    if warning and main:
      print(warning, flush=True)
    state = checkpoint.restore(path, abstract)    # before any compile: a bad one fails at once
    start = int(meta["iteration"])
    purge = int(meta["env_steps"]) + 1
    if main:
      kept = logs.truncate_metrics(os.path.join(logdir, logs.METRICS_FILE), int(meta["env_steps"]),
                                   max_logged_iteration=start)
      print(f"[train] resumed {path} (iteration {start}, {meta['env_steps']} env steps; "
            f"{kept} metrics records kept)", flush=True)
      _write_config(logdir, cfg)      # a resumable field (--env-steps) may have changed
  else:
    start = 0
  # The programs this run will call compile on worker threads while init runs: XLA compiles one
  # program on about one core, so on 2 cores the start-up overlaps. (A finished run resumed
  # compiles nothing.)
  if start < n_iter:
    iter_v = compile_ahead(iter_v, abstract, memory_check("iteration"))
  if in_stream is not None:
    if start < n_iter:
      in_stream.compile_ahead(abstract, memory_check)
  elif start < n_iter or not resume:
    eval_v = compile_ahead(eval_v, abstract, memory_check("evaluation"))
  fresh = False          # this call made the run dir (or found it empty): a refusal undoes it
  if not resume:
    made_dir = not os.path.isdir(logdir)
    fresh = made_dir or not os.listdir(logdir)
    os.makedirs(logdir, exist_ok=True)
    if main:
      _write_config(logdir, cfg)
    t0 = time.time()
    state = init_v(keys, hp)
    jax.block_until_ready(state)
  # XLA's own memory figure for each program, before anything is recorded: a config the estimate
  # let through stops here, with the run dir as it was (a new one is removed again).
  try:
    for fn in (iter_v, eval_v) + (in_stream.programs() if in_stream is not None else ()):
      if hasattr(fn, "ready"):
        fn.ready()
  except MemoryError:
    if fresh and main:
      os.remove(os.path.join(logdir, "config.json"))
      if made_dir and not os.listdir(logdir):
        os.rmdir(logdir)
    raise
  if not resume:
    if main:
      print(f"[train] {cfg.task} / {cfg.variant} / distractor {cfg.distractor}: {cfg.seeds} seeds on "
            f"{n_dev} {jax.devices()[0].platform} device(s), {n_iter} iterations; prefill + compile "
            f"{time.time() - t0:.1f}s; memory estimate {est.per_device / memory.GiB:.2f} GiB/device"
            + "".join(f", {k} program {v:.2f}" for k, v in compiled_gib.items())
            + f" (XLA) of {limit / memory.GiB:.1f} ({source})", flush=True)

  logger = logs.RunLogger(logdir, purge_step=purge) if main else None
  steps_per_iter = cfg.env_steps_per_iteration(L) * cfg.seeds
  last = {"train/return": float("nan"), "eval/return": float("nan"), "sim": float("nan")}
  durations = []
  it = start
  bar = progress.Progress(cfg.env_steps, label=f"[train x{cfg.seeds} seeds; per-seed rates]") if main else None
  try:
    with _StopFlag() as flag:
      if not resume and in_stream is not None:
        state = in_stream.start(state, 0, logger, last)
      elif not resume:
        ev = _evaluate(cfg, eval_v, state, logdir, main)
        last.update({k: float(np.mean(v)) for k, v in ev.items()})
        host = sharding.to_host({"env_steps": state.env_steps})
        for rec in _records(cfg, host["env_steps"], 0, ev, {}):
          logger and logger.write(rec)
      while it < n_iter and not sharding.any_process(flag.stop):
        t0 = time.time()
        state, m = iter_v(state)
        m = sharding.to_host(m)
        host = sharding.to_host({"env_steps": state.env_steps})
        dt = time.time() - t0
        it += 1
        if it > start + 1 or n_iter - start == 1:
          durations.append(dt)
        timing = {"fps": steps_per_iter / dt, "updates_per_s": cfg.updates_per_iter * cfg.seeds / dt,
                  "time/iteration_s": dt}
        due = it % eval_period == 0 or it == n_iter
        if due and in_stream is None:
          ev = _evaluate(cfg, eval_v, state, logdir, main)
          m.update(ev)
          last.update({k: float(np.mean(v)) for k, v in ev.items()})
        train_return = float(np.mean(m["train/return"]))   # NaN: no episode ended (collect_steps)
        if np.isfinite(train_return) or not cfg.streaming:
          last["train/return"] = train_return
        for rec in _records(cfg, host["env_steps"], it, m, timing):
          logger and logger.write(rec)
        if in_stream is not None:   # the ended evaluations' records, then the one due now
          state = in_stream.finish_done(state, it, logger, last)
          if due:
            state = in_stream.start(state, it, logger, last)
          if it == n_iter:
            state = in_stream.finish_all(state, it, logger, last)
        if bar is not None:
          bar.update(int(host["env_steps"][0]), it * cfg.updates_per_iter,
                     {"train/return": last["train/return"], "eval/return": last["eval/return"],
                      "sim": last["sim"]}, force=True)
        if it % cfg.checkpoint_every == 0:
          logger and logger.flush()     # TensorBoard's events up to the checkpoint reach the disk
          checkpoint.save(logdir, state, it, int(host["env_steps"][0]), cfg, cfg.capacity(L))
      if it < n_iter and not flag.stop and main:
        print(f"\n[train] another process got a stop signal: checkpointing iteration {it} and "
              "stopping with it", flush=True)
    # normal end or a stop signal: the state matches the last logged iteration
    logger and logger.flush()
    checkpoint.save(logdir, state, it, int(sharding.to_host(state.env_steps)[0]), cfg, cfg.capacity(L))
  finally:
    if bar is not None:
      bar.close()
    if logger is not None:
      logger.close()
  summary = (_summarise(cfg, logdir, it, n_iter, last, durations) if main
             else {"iterations_done": it, "iterations_total": n_iter, "finished": it >= n_iter})
  return summary


class _StreamEvals:
  """eval_in_stream's host side (train/stream_eval.py): starts a group of eval envs when an
  evaluation is due, and finishes and logs the groups whose episodes ended. An evaluation's records
  carry the env steps and iteration it was due at, and `eval/logged_iteration`, the iteration after
  which it was written (--resume drops the records written after its checkpoint)."""

  def __init__(self, cfg, programs: dict, episode_len: int, logdir: str, main: bool):
    self.cfg, self.L, self.logdir, self.main = cfg, episode_len, logdir, main
    self.start_v, self.finish_v, self.drain_v = (programs[k] for k in ("eval_start", "eval_finish", "eval_drain"))

  def compile_ahead(self, abstract, memory_check) -> None:
    self.start_v = compile_ahead(self.start_v, abstract)
    self.finish_v = compile_ahead(self.finish_v, abstract, memory_check("evaluation"))
    self.drain_v = compile_ahead(self.drain_v, abstract)

  def programs(self) -> tuple:
    return self.start_v, self.finish_v, self.drain_v

  def _groups(self, state):
    """(status [G], done [G]) of seed 0 (every seed runs the same schedule)."""
    es = state.stream["eval"]
    h = sharding.to_host({"status": es.status, "t": es.t})
    return h["status"][0], stream_eval.done(h["status"], h["t"], self.L)[0]

  def finish_done(self, state, it: int, logger, last: dict):
    """Finishes and logs every group whose episodes ended, in the order they were started."""
    for _ in range(int(self._groups(state)[1].sum())):
      state, ev = self.finish_v(state)
      ev = sharding.to_host(ev)
      frames, steps, at = ev.pop("frames"), ev.pop("eval/env_steps"), ev.pop("eval/iteration")
      _write_eval_video(self.cfg, self.logdir, self.main, int(steps[0]), frames)
      last.update({k: float(np.mean(v)) for k, v in ev.items()})
      for rec in _records(self.cfg, steps, int(at[0]), ev, {"eval/logged_iteration": it}):
        logger and logger.write(rec)
    return state

  def start(self, state, it: int, logger, last: dict):
    """Starts the evaluation due after iteration `it` in a free group (none free: the running
    ones are drained and finished first)."""
    if self._groups(state)[0].all():
      state = self.finish_all(state, it, logger, last)
    return self.start_v(state)

  def finish_all(self, state, it: int, logger, last: dict):
    """Ticks the eval envs alone until every running group is done, then finishes them."""
    if self._groups(state)[0].any():
      state = self.drain_v(state)
    return self.finish_done(state, it, logger, last)


def compile_ahead(jitted, abstract, check: Callable | None = None) -> Callable:
  """`jitted`, compiled for `abstract` on a daemon thread; calling the result waits for the
  compile, runs `check(executable)` the first time (it may raise), then runs the executable. The
  process waits for the thread at exit. (Also used by scripts/bench_train.py --compile-ahead.)"""
  out: dict = {}

  def work():
    try:
      out["exe"] = jitted.lower(abstract).compile()
    except BaseException as e:  # re-raised in the caller's thread
      out["error"] = e

  thread = threading.Thread(target=work, name=f"compile-{jitted.__name__}", daemon=True)
  thread.start()
  # A compile still running when the interpreter shuts down (an error raised meanwhile) aborts the
  # process from C++ ("FATAL: exception not rethrown"): wait for it at exit instead.
  atexit.register(thread.join)

  def ready():
    thread.join()
    if "error" in out:
      raise out["error"]
    if check is not None and not out.get("checked"):
      check(out["exe"])
      out["checked"] = True
    return out["exe"]

  def call(*args):
    return ready()(*args)
  call.ready = ready
  return call


def _evaluate(cfg, eval_v, state, logdir: str, main: bool) -> dict:
  """Runs eval on all seeds; writes seed 0's mp4 and refreshes the curve PNG; returns scalars."""
  ev = sharding.to_host(eval_v(state))
  frames = ev.pop("frames")
  steps = int(sharding.to_host(state.env_steps)[0])      # every process: an allgather across hosts
  _write_eval_video(cfg, logdir, main, steps, frames)
  return ev


def _write_eval_video(cfg, logdir: str, main: bool, env_steps: int, frames) -> None:
  """`videos/eval_<env steps>.mp4`: seed 0's eval episode (`frames` [seeds, L+1, H, W, 3])."""
  if main and cfg.video:
    logs.write_video(os.path.join(logdir, "videos", f"eval_{env_steps:08d}.mp4"), frames[0], fps=25)


def _summarise(cfg, logdir, it, n_iter, last, durations) -> dict:
  """summary.json, the learning-curve PNG and a console summary."""
  records = logs.read_metrics(logdir)
  evals = [r for r in records if r.get("eval/return") is not None]
  final_iter = max((r["iteration"] for r in evals), default=0)
  final = [r for r in evals if r["iteration"] == final_iter]
  summary = {
      "task": cfg.task, "variant": cfg.variant, "distractor": cfg.distractor, "seeds": cfg.seeds,
      "iterations_done": it, "iterations_total": n_iter, "finished": it >= n_iter,
      "env_steps": max((r["env_steps"] for r in records), default=0),
      "eval/return": [r["eval/return"] for r in final], "sim": [r.get("sim") for r in final],
      "eval/return_mean": float(np.mean([r["eval/return"] for r in final])) if final else None,
      "train/return_last": last["train/return"],
      "seconds_per_iteration": float(np.mean(durations)) if durations else None,
  }
  summary = logs.to_python(summary)   # strict JSON: no NaN (a stop before any iteration)
  tmp = os.path.join(logdir, "summary.json.tmp")
  with open(tmp, "w") as f:
    json.dump(summary, f, indent=1, allow_nan=False)
  os.replace(tmp, os.path.join(logdir, "summary.json"))
  # A run stopped before its first evaluation was logged (SIGTERM or Ctrl-C in the first
  # iterations; in the stream an evaluation takes ~17 of them) has no curve to draw: say so, do
  # not fail the stop that has just checkpointed
  curves = any(plots.per_seed_series(records, k) for k in ("eval/return", "sim"))
  if curves:
    plots.learning_curves([logdir], os.path.join(logdir, "curves.png"),
                          y=["eval/return", "sim"], title=f"{cfg.task} / {cfg.distractor}")
  else:
    print("[train] no evaluation logged yet: curves.png not written", flush=True)
  print(plots.summary(records), flush=True)
  print(f"[train] done {it}/{n_iter} iterations; run dir {logdir} (metrics.jsonl, "
        f"{'curves.png, ' if curves else ''}videos/, checkpoints/, summary.json)", flush=True)
  return summary
