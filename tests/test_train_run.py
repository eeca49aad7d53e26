"""The host loop on the fake env/agent: existing logdir refused, memory estimate refuses an oversize
run, SIGKILL after a checkpoint + --resume gives the same metrics.jsonl as an uninterrupted run
(subprocesses), corrupt / incompatible checkpoints give a clear error and overwrite nothing."""
import errno
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import types

import jax
import numpy as np
import pytest

from mjx_infopower.train import checkpoint
from mjx_infopower.train import config
from mjx_infopower.train import logs
from mjx_infopower.train import loop

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = dict(image_size=8, env_steps=84, prefill_episodes=2, updates_per_iter=2, batch_size=2,
             seq_len=4, eval_every=24, sim_points=5, seeds=2, checkpoint_every=2, episode_steps=0)


def _factories():
  from tests.test_train_fakes import FakeAgent, FakeEnv
  return dict(env_factory=lambda cfg, split: FakeEnv(test=split == "test"),
              agent_factory=lambda cfg, env: FakeAgent())


def drive(logdir: str, resume: bool, kill_after_iteration: int, overrides: str) -> None:
  """Subprocess entry: a fake-env run (or the real one with `_real`); SIGKILLs itself once the
  last seed's record of `kill_after_iteration` is written."""
  from mjx_infopower.train import logs
  overrides = json.loads(overrides)
  real = overrides.pop("_real", False)      # the debug preset on the real env and agent
  term_after = overrides.pop("_sigterm_after", 0)
  kill_key = overrides.pop("_kill_on", "iteration")   # the record field kill_after_iteration matches
  if term_after:   # SIGTERM to this process alone once it has gathered that many iterations' metrics
    from mjx_infopower.train import sharding
    to_host, seen = sharding.to_host, []

    def to_host_then_maybe_term(tree):
      out = to_host(tree)
      if isinstance(tree, dict) and "train/return" in tree:
        seen.append(1)
        if len(seen) == term_after:
          os.kill(os.getpid(), signal.SIGTERM)
      return out

    sharding.to_host = to_host_then_maybe_term
  cfg = config.load("debug", **overrides) if real else config.load("debug", **{**SMALL, **overrides})
  if kill_after_iteration > 0:
    write = logs.RunLogger.write
    last_seed = cfg.seed + cfg.seeds - 1

    def write_then_maybe_die(self, record):
      out = write(self, record)
      if record.get(kill_key) == kill_after_iteration and record.get("seed") == last_seed:
        os.kill(os.getpid(), signal.SIGKILL)
      return out

    logs.RunLogger.write = write_then_maybe_die
  if cfg.distributed:   # initialised already, as a sweep's second run finds it: run must not redo it
    from mjx_infopower.train import sharding
    sharding.maybe_initialize_distributed(cfg)
  loop.run(cfg, logdir, resume=resume, **({} if real else _factories()))


def _start(logdir, resume=False, kill=0, **overrides) -> subprocess.Popen:
  code = ("import sys; from tests.test_train_run import drive; "
          "drive(sys.argv[1], sys.argv[2] == '1', int(sys.argv[3]), sys.argv[4])")
  env = {**os.environ, "PYTHONPATH": ROOT, "JAX_PLATFORMS": "cpu", "MUJOCO_GL": "osmesa",
         "PYOPENGL_PLATFORM": "osmesa",
         "JAX_COMPILATION_CACHE_DIR": os.path.join(ROOT, ".cache", "jax")}
  return subprocess.Popen([sys.executable, "-c", code, logdir, "1" if resume else "0", str(kill),
                           json.dumps(overrides)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)


def _wait(proc: subprocess.Popen, timeout: float = 600) -> subprocess.CompletedProcess:
  try:
    out, err = proc.communicate(timeout=timeout)
  except subprocess.TimeoutExpired:
    proc.kill()
    out, err = proc.communicate()
    err += f"\n[test] killed after {timeout} s"
  return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def _run(logdir, resume=False, kill=0, **overrides):
  return _wait(_start(logdir, resume, kill, **overrides))


def _metrics(logdir):
  with open(os.path.join(logdir, "metrics.jsonl")) as f:
    recs = [json.loads(line) for line in f]
  return [{k: v for k, v in r.items() if k not in loop.TIMING_KEYS} for r in recs]


def test_resume_under_other_xla_flags_warns():
  meta = {"xla_flags": "--xla_backend_optimization_level=0"}
  assert checkpoint.flags_warning(meta, " --xla_backend_optimization_level=0 ") is None
  assert checkpoint.flags_warning({}, "") is None                   # older checkpoints: no record
  msg = checkpoint.flags_warning(meta, "")
  assert "not bit for bit" in msg and "optimization_level=0" in msg


def test_a_checkpoint_with_zero_size_arrays_and_a_none_field_round_trips(tmp_path):
  """orbax cannot save zero-size arrays (an MJX state's `act`, say), so they are left out and
  rebuilt; a None field beside them stays None and does not shift the leaves after it (a
  RunState field added as None made the forty-fifth session's streaming runs of a real env
  unresumable until it did not)."""
  import flax.struct
  import jax.numpy as jnp

  @flax.struct.dataclass
  class S:
    a: jax.Array
    none: object
    b: dict

  state = S(a=jnp.arange(3.0), none=None, b={"empty": jnp.zeros((2, 0)), "x": jnp.ones(4, jnp.int32)})
  path = checkpoint.save(str(tmp_path), state, 1, 0, config.load("debug"), 1)
  back = checkpoint.restore(path, jax.eval_shape(lambda: state))
  assert back.none is None and back.b["empty"].shape == (2, 0)
  jax.tree.map(np.testing.assert_array_equal, back, state)


def test_a_full_disk_stops_the_save_with_its_figures_and_keeps_the_older_checkpoint(tmp_path, monkeypatch):
  """A save that finds the disk full (orbax's error, as a 1.3 MB tmpfs gave it here) removes what it
  wrote and says what is free, the state's size and the checkpoint --resume continues from; the
  start-up warning counts the checkpoints still to be written."""
  import jax.numpy as jnp
  import orbax.checkpoint as ocp
  from mjx_infopower.train import memory

  cfg = config.load("debug")
  state = {"replay": jnp.zeros((64, 8, 8, 3), jnp.uint8), "w": jnp.ones(16)}
  first = checkpoint.save(str(tmp_path), state, 1, 40, cfg, 1)

  def full_disk(self, path, item, *a, **k):
    os.makedirs(path + ".orbax-checkpoint-tmp")        # what orbax had written when it failed
    raise ValueError(f'RESOURCE_EXHAUSTED: Error writing "w/0.0" in OCDBT database at local file '
                     f'"{path}.orbax-checkpoint-tmp/ocdbt.process_0/": Failed to write 458910 bytes to '
                     "file 8: No space left on device [os_error_code='28']")

  monkeypatch.setattr(ocp.StandardCheckpointer, "save", full_disk)
  with pytest.raises(checkpoint.CheckpointWriteError, match=r"no space left on device writing "
                     r"checkpoint .*iter_00000002 .*GiB free.*iter_00000001 \(iteration 1, 40 env steps\)"
                     r".*--resume") as e:
    checkpoint.save(str(tmp_path), state, 2, 80, cfg, 1)
  assert e.value.errno == errno.ENOSPC and f"{memory.nbytes(state) / memory.GiB:.3g} GiB" in str(e.value)
  assert [os.path.basename(p) for p in os.listdir(tmp_path / "checkpoints")] == ["iter_00000001"]
  jax.tree.map(np.testing.assert_array_equal, checkpoint.restore(first, jax.eval_shape(lambda: state)), state)
  # any other orbax failure is not a full disk: it goes up as it was
  monkeypatch.setattr(ocp.StandardCheckpointer, "save", lambda *a, **k: (_ for _ in ()).throw(ValueError("other")))
  with pytest.raises(ValueError, match="^other$"):
    checkpoint.save(str(tmp_path), state, 3, 120, cfg, 1)
  # the warning: KEEP + 1 states less the complete checkpoints there (one here)
  gib = 1024 ** 3
  monkeypatch.setattr(checkpoint.shutil, "disk_usage", lambda p: types.SimpleNamespace(free=int(2.5 * gib)))
  assert checkpoint.disk_warning(str(tmp_path), gib) is None          # (2 + 1 - 1) x 1 GiB fit
  w = checkpoint.disk_warning(str(tmp_path / "new"), gib)              # 3 x 1 GiB do not
  assert w and "2.5 GiB free" in w and "up to 3 GiB" in w, w


def test_a_run_stopped_before_its_first_evaluation_summarises_without_a_curve(tmp_path, capsys):
  """SIGTERM in the first iterations (an evaluation in the stream takes ~17 on walker): the
  summary is written and the stop ends cleanly, with no curve to draw (it raised before)."""
  cfg = config.load("debug", **SMALL)
  logdir = str(tmp_path / "run")
  with logs.RunLogger(logdir, tensorboard=False) as log:
    for seed in range(cfg.seeds):
      log.write({"seed": seed, "env_steps": 24, "iteration": 1, "train/return": None, "loss/kl": 1.0})
  summary = loop._summarise(cfg, logdir, 1, 5, {"train/return": float("nan")}, [2.0])
  assert summary["finished"] is False and summary["eval/return"] == [] and summary["eval/return_mean"] is None
  assert summary["train/return_last"] is None       # NaN before any episode ended: strict JSON
  with open(os.path.join(logdir, "summary.json")) as f:
    assert json.loads(f.read(), parse_constant=lambda c: pytest.fail(f"{c} in summary.json")) == summary
  assert not os.path.exists(os.path.join(logdir, "curves.png"))
  out = capsys.readouterr().out
  assert "no evaluation logged yet: curves.png not written" in out and "done 1/5 iterations" in out


def test_existing_logdir_is_refused(tmp_path):
  (tmp_path / "metrics.jsonl").write_text("precious\n")
  cfg = config.load("debug", **SMALL)
  with pytest.raises(FileExistsError, match="--resume"):
    loop.run(cfg, str(tmp_path), **_factories())
  assert (tmp_path / "metrics.jsonl").read_text() == "precious\n"


def test_memory_estimate_refuses_oversize_run(tmp_path):
  cfg = config.load("debug", **{**SMALL, "replay_capacity": 200_000, "memory_limit_gb": 0.05})
  with pytest.raises(MemoryError) as e:
    loop.run(cfg, str(tmp_path / "run"), **_factories())
  msg = str(e.value)
  assert "exceeds 90% of the 0.05 GiB limit (--memory-limit-gb)" in msg, msg
  assert "--seeds" in msg and "--replay-capacity" in msg, msg
  # the capacity it names does fit
  cap = int(msg.split("--replay-capacity ")[1].split()[0])
  assert cap > 0
  ok = config.load("debug", **{**SMALL, "replay_capacity": cap, "memory_limit_gb": 0.05})
  env, agent = _factories()["env_factory"](ok, "train"), _factories()["agent_factory"](ok, None)
  from mjx_infopower.train import memory, program
  init_fn, _, _ = program.make_train(ok, env, env, agent)
  hp = {k: v[0] for k, v in program.per_seed_hparams(ok).items()}
  shapes = jax.eval_shape(init_fn, jax.random.PRNGKey(0), hp)
  memory.check(ok, memory.estimate(ok, shapes, env.episode_length, 1), int(0.05 * memory.GiB), "test", 1)


def test_sigkill_then_resume_matches_uninterrupted_and_bad_checkpoints_refused(tmp_path):
  full, cut = str(tmp_path / "full"), str(tmp_path / "cut")
  r = _run(full)
  assert r.returncode == 0, r.stderr[-3000:]
  r = _run(cut, kill=3)                       # checkpoint at 2, record of 3 written, then SIGKILL
  assert r.returncode == -signal.SIGKILL, (r.returncode, r.stderr[-3000:])
  assert [os.path.basename(p) for p in checkpoint.complete(cut)] == ["iter_00000002"]
  assert max(m["iteration"] for m in _metrics(cut)) == 3

  # a corrupt copy: clear error, nothing overwritten
  bad = str(tmp_path / "bad")
  shutil.copytree(cut, bad)
  for dirpath, _, files in os.walk(os.path.join(bad, "checkpoints", "iter_00000002", "state")):
    for name in files:
      with open(os.path.join(dirpath, name), "wb") as f:
        f.write(b"garbage")
  before = open(os.path.join(bad, "metrics.jsonl")).read()
  r = _run(bad, resume=True)
  assert r.returncode != 0 and "CheckpointError" in r.stderr and "corrupt" in r.stderr, r.stderr[-3000:]
  assert open(os.path.join(bad, "metrics.jsonl")).read() == before
  # an incompatible config: clear error naming the field
  r = _run(bad, resume=True, batch_size=3)
  assert r.returncode != 0 and "incompatible" in r.stderr and "batch_size" in r.stderr, r.stderr[-3000:]
  assert open(os.path.join(bad, "metrics.jsonl")).read() == before
  # more env steps with the default capacity (= the whole run) would change the replay's shape
  r = _run(bad, resume=True, env_steps=120)
  assert r.returncode != 0 and "--replay-capacity" in r.stderr, r.stderr[-3000:]

  # TensorBoard's events reached the disk up to the checkpoint (flushed before each save)
  ckpt_steps = checkpoint.latest(cut)[1]["env_steps"]
  tb = logs.read_tensorboard_scalars(cut)
  steps = [step for step, _ in tb.get("iteration/seed0", [])]
  assert steps and max(steps) >= ckpt_steps, (steps, ckpt_steps, sorted(tb))
  # a save killed half-way (orbax's temporary directory left behind) is redone, not skipped
  last = os.path.basename(checkpoint.complete(full)[-1])
  os.makedirs(os.path.join(cut, "checkpoints", last, "state.orbax-checkpoint-tmp-1"))

  r = _run(cut, resume=True)
  assert r.returncode == 0, r.stderr[-3000:]
  assert "resumed" in r.stdout
  a, b = _metrics(full), _metrics(cut)
  assert len(a) == len(b) and len(a) > 0
  assert a == b
  assert os.path.exists(os.path.join(cut, "curves.png")) and os.path.exists(os.path.join(cut, "summary.json"))
  assert os.path.basename(checkpoint.complete(cut)[-1]) == last

  # a finished run resumed: nothing to do, exits 0, changes nothing
  before = open(os.path.join(full, "metrics.jsonl")).read()
  r = _run(full, resume=True)
  assert r.returncode == 0 and "resumed" in r.stdout, (r.returncode, r.stderr[-3000:])
  assert open(os.path.join(full, "metrics.jsonl")).read() == before

  # killed before its first checkpoint: --resume starts it over, and ends as the uninterrupted run
  early = str(tmp_path / "early")
  r = _run(early, kill=1)
  assert r.returncode == -signal.SIGKILL and not checkpoint.complete(early), r.stderr[-3000:]
  r = _run(early, resume=True, batch_size=3)
  assert r.returncode != 0 and "batch_size" in r.stderr, r.stderr[-3000:]
  r = _run(early, resume=True)
  assert r.returncode == 0, r.stderr[-3000:]
  assert "starting the run over" in r.stdout
  assert _metrics(early) == a


def test_evaluations_in_the_stream_log_evaluates_results_and_resume_exactly(tmp_path):
  """eval_in_stream: the run's evaluations (logged when their episodes end) equal the plain
  streaming run's at the same iterations, its training records are the plain run's, and a run
  killed after an evaluation was logged past its checkpoint resumes to the uninterrupted records."""
  over = dict(envs_per_seed=2, collect_steps=4, eval_episodes=2, checkpoint_every=3)
  cfg = config.load("debug", **{**SMALL, **over})
  plain, full, cut = (str(tmp_path / n) for n in ("plain", "full", "cut"))
  loop.run(cfg, plain, **_factories())
  loop.run(config.load("debug", **{**SMALL, **over, "eval_in_stream": True}), full, **_factories())
  a, b = _metrics(plain), _metrics(full)
  # an iteration in which no episode ended: train/return null in JSON and no TensorBoard point
  rets = [(r["env_steps"], r["train/return"]) for r in a if r["seed"] == cfg.seed and "train/return" in r]
  assert any(v is None for _, v in rets) and any(v is not None for _, v in rets), rets
  tb = logs.read_tensorboard_scalars(plain)
  assert [s for s, _ in tb[f"train/return/seed{cfg.seed}"]] == [s for s, v in rets if v is not None]
  evals = {(r["seed"], r["iteration"]): r for r in b if "eval/logged_iteration" in r}
  # due after iterations 0, 2, 4 (eval_period 2) and 5 (the last); each takes 2 iterations (6 ticks)
  assert sorted({(it, r["eval/logged_iteration"]) for (_, it), r in evals.items()}) == [(0, 2), (2, 4), (4, 5), (5, 5)]
  for r in a:
    if r.get("eval/return") is not None:
      e = evals[(r["seed"], r["iteration"])]
      assert e["env_steps"] == r["env_steps"]
      np.testing.assert_allclose([e["eval/return"], e["sim"]], [r["eval/return"], r["sim"]], rtol=1e-5)
  train = lambda recs: [{k: v for k, v in r.items() if k not in ("eval/return", "sim")}
                        for r in recs if "eval/logged_iteration" not in r and r["iteration"] > 0]
  for x, y in zip(train(a), train(b), strict=True):
    assert x.keys() == y.keys() and all(np.isclose(x[k], y[k], rtol=1e-5) if isinstance(x[k], float)
                                        else x[k] == y[k] for k in x), (x, y)
  assert sorted(os.listdir(os.path.join(full, "videos"))) == sorted(os.listdir(os.path.join(plain, "videos")))
  # killed once the evaluation due at 2 is logged (after iteration 4; checkpoint at 3): --resume
  # drops that record with iteration 4's and writes them again as the uninterrupted run does
  r = _run(cut, kill=4, _kill_on="eval/logged_iteration", eval_in_stream=True, **over)
  assert r.returncode == -signal.SIGKILL, (r.returncode, r.stderr[-3000:])
  assert [os.path.basename(p) for p in checkpoint.complete(cut)] == ["iter_00000003"]
  r = _run(cut, resume=True, eval_in_stream=True, **over)
  assert r.returncode == 0, r.stderr[-3000:]
  assert _metrics(cut) == b


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("localhost", 0))
    return s.getsockname()[1]


def test_two_processes_equal_one_and_a_signal_to_one_stops_both(tmp_path):
  """Multi-host (jax.distributed over 2 CPU processes on this machine, one device each, one shared
  logdir): the per-seed records equal a one-process run's; a SIGTERM that reaches process 1 alone
  (after its iteration 3) stops both processes after that iteration, with a checkpoint; and that
  2-process checkpoint resumes in one process to the uninterrupted run's records. Floats agree to
  ~1e-6, not bitwise: one device runs both seeds, two run one each (test_sharding.py's note)."""
  ref, multi = str(tmp_path / "ref"), str(tmp_path / "multi")
  port = _free_port()
  dist = [dict(distributed=True, coordinator_address=f"localhost:{port}", num_processes=2,
               process_id=i) for i in range(2)]
  procs = [_start(multi, **dist[0]), _start(multi, _sigterm_after=3, **dist[1])]
  r = _run(ref)
  assert r.returncode == 0, r.stderr[-3000:]
  p0, p1 = (_wait(p, timeout=240) for p in procs)
  assert p0.returncode == 0 and p1.returncode == 0, (p0.stderr[-3000:], p1.stderr[-3000:])
  assert "signal" in p1.stdout and "2 seeds on 2 cpu device(s)" in p0.stdout, (p0.stdout, p1.stdout)
  assert "another process got a stop signal: checkpointing iteration 3" in p0.stdout, p0.stdout
  assert p1.stdout.count("[train]") == 1, p1.stdout       # process 1 logs nothing but its signal
  assert [os.path.basename(p) for p in checkpoint.complete(multi)] == ["iter_00000002", "iter_00000003"]
  with open(os.path.join(multi, "summary.json")) as f:
    assert json.load(f)["finished"] is False
  assert max(m["iteration"] for m in _metrics(multi)) == 3

  r = _run(multi, resume=True)            # one process, one device
  assert r.returncode == 0 and "resumed" in r.stdout, r.stderr[-3000:]
  a, b = _metrics(ref), _metrics(multi)
  assert len(a) == len(b) and max(m["iteration"] for m in a) == 5
  for x, y in zip(a, b):
    assert x.keys() == y.keys(), (x.keys(), y.keys())
    for k in x:
      if isinstance(x[k], float):
        assert abs(x[k] - y[k]) <= 1e-6 + 1e-5 * abs(x[k]), (k, x, y)
      else:
        assert x[k] == y[k], (k, x, y)


@pytest.mark.slow
@pytest.mark.parametrize("in_stream", [False, True], ids=["eval-apart", "eval-in-stream"])
def test_sigkill_then_resume_real_env_debug_preset(tmp_path, in_stream):
  """The same exactness check with the real env and agent (debug preset; a few minutes on 2 cores),
  its envs streaming (`collect_steps`): the checkpoint then holds the envs' mid-episode states too
  (MJX data, zero-size arrays included); with eval_in_stream also a running evaluation's, on the
  test split of procedural videos."""
  full, cut = str(tmp_path / "full"), str(tmp_path / "cut")
  # 2 envs x 7 ticks per iteration, 21 ticks of prefill per env: 4 iterations reach 184 env steps
  over = dict(_real=True, env_steps=184, checkpoint_every=2, envs_per_seed=2, collect_steps=7)
  if in_stream:   # an evaluation due after every iteration, each 20 ticks (3 iterations): 3 groups
    over.update(eval_in_stream=True, distractor="procedural")
  r = _run(full, **over)
  assert r.returncode == 0, r.stderr[-3000:]
  r = _run(cut, kill=3, **over)
  assert r.returncode == -signal.SIGKILL, (r.returncode, r.stderr[-3000:])
  r = _run(cut, resume=True, **over)
  assert r.returncode == 0, r.stderr[-3000:]
  a, b = _metrics(full), _metrics(cut)
  assert len(a) == len(b) and max(m["iteration"] for m in a) == 4
  assert a == b


def test_memory_estimate_counts_the_replicated_videos_once_per_device():
  from mjx_infopower.train import memory, program
  cfg = config.load("debug", **SMALL)
  env, agent = _factories()["env_factory"](cfg, "train"), _factories()["agent_factory"](cfg, None)
  init_fn, _, _ = program.make_train(cfg, env, env, agent)
  hp = {k: v[0] for k, v in program.per_seed_hparams(cfg).items()}
  shapes = jax.eval_shape(init_fn, jax.random.PRNGKey(0), hp)
  videos = jax.ShapeDtypeStruct((100, 50, 64, 64, 3), "uint8")       # 61.4 MB, like a 100-video set
  base = memory.estimate(cfg, shapes, env.episode_length, 1)
  # the same array given for both splits is counted once
  est = memory.estimate(cfg, shapes, env.episode_length, 1, shared={"train": videos, "eval": videos})
  assert est.shared_bytes == 100 * 50 * 64 * 64 * 3
  assert est.per_device == base.per_device + est.shared_bytes      # once per device, not per seed
  limit = int((base.per_device + est.shared_bytes) / memory.HEADROOM) - 1   # videos tip it over
  memory.check(cfg, base, limit, "test", 1)
  with pytest.raises(MemoryError) as e:
    memory.check(cfg, est, limit, "test", 1)
  msg = str(e.value)
  assert "GiB distractor videos" in msg, msg
  # the seed count it names fits beside the videos
  seeds = int(msg.split("--seeds ")[1].split(";")[0])
  assert seeds == cfg.seeds - 1, msg
  fewer = config.load("debug", **{**SMALL, "seeds": seeds})
  memory.check(fewer, memory.estimate(fewer, shapes, env.episode_length, 1, shared={"v": videos}),
               limit, "test", 1)
  # videos alone over the limit: no seed count or capacity fits
  with pytest.raises(MemoryError, match=r"fits: none;.*capacity that fits 2 seeds: none \(the smallest replay this "
                     r"config accepts is \d+ frames.*videos alone"):
    memory.check(cfg, est, est.shared_bytes, "test", 1)


def test_memory_suggestions_fit_and_are_the_largest():
  """The seed count and capacity a refusal names fit when estimated again, and one more does not
  (the replay's write counter, not a frame, is part of its bytes); streaming, the capacity is a
  multiple of the envs per seed (one ring each) and one more ring's worth does not fit."""
  import random
  from types import SimpleNamespace
  from mjx_infopower.train import memory
  rng = random.Random(0)
  for _ in range(3000):
    frame, other, act = rng.choice([12_317, 49_181, 201]), rng.randint(0, 10**8), rng.randint(0, 10**8)
    devices, spd, shared = rng.choice([1, 2, 4]), rng.randint(1, 8), rng.choice([0, rng.randint(0, 10**8)])

    def est(capacity, seeds_per_device):
      replay = capacity * frame + 4
      return memory.Estimate(state_bytes=other + replay, replay_bytes=replay, activation_bytes=act,
                             frame_bytes=frame, seeds_per_device=seeds_per_device, shared_bytes=shared,
                             min_capacity=50)
    e = est(rng.randint(100, 10**5), spd)
    limit = rng.randint(1, int(e.per_device / memory.HEADROOM))
    if e.per_device <= memory.HEADROOM * limit:
      continue
    k, streaming = rng.choice([1, 3, 16]), rng.random() < 0.5   # streaming: one ring per env
    with pytest.raises(MemoryError) as err:
      memory.check(SimpleNamespace(seeds=spd * devices, streaming=streaming, envs_per_seed=k), e,
                   limit, "t", devices)
    msg = str(err.value)
    if "--seeds " in msg:
      seeds = int(msg.split("--seeds ")[1].split()[0].rstrip(";"))
      assert seeds > 0 and seeds % devices == 0
      assert est(e.replay_bytes // frame, seeds // devices).per_device <= memory.HEADROOM * limit
      assert est(e.replay_bytes // frame, seeds // devices + 1).per_device > memory.HEADROOM * limit
    if "--replay-capacity " in msg:
      cap = int(msg.split("--replay-capacity ")[1].split()[0])
      step = k if streaming else 1
      assert cap >= 50 and cap % step == 0
      assert est(cap, spd).per_device <= memory.HEADROOM * limit < est(cap + step, spd).per_device


def test_a_gpu_refusal_names_the_preallocated_fraction(monkeypatch):
  """On a GPU the limit is JAX's preallocated share of the card: the refusal says how to raise it."""
  from types import SimpleNamespace
  from mjx_infopower.train import memory
  e = memory.Estimate(state_bytes=10 * memory.GiB, replay_bytes=9 * memory.GiB, activation_bytes=memory.GiB,
                      frame_bytes=12_288, seeds_per_device=8)
  cfg = SimpleNamespace(seeds=8, streaming=False, envs_per_seed=1)
  monkeypatch.delenv("XLA_PYTHON_CLIENT_MEM_FRACTION", raising=False)
  with pytest.raises(MemoryError, match=r"XLA_PYTHON_CLIENT_MEM_FRACTION=0.75 \(the default\): a larger one"):
    memory.check(cfg, e, 60 * memory.GiB, "gpu memory_stats()['bytes_limit']", 1)
  monkeypatch.setenv("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.8")
  with pytest.raises(MemoryError, match=r"MEM_FRACTION=0.8: a larger"):
    memory.check(cfg, e, 60 * memory.GiB, "gpu memory_stats()['bytes_limit']", 1)
  with pytest.raises(MemoryError) as err:                     # the host's RAM: nothing to raise
    memory.check(cfg, e, 60 * memory.GiB, "host RAM", 1)
  assert "MEM_FRACTION" not in str(err.value)


def test_activation_estimate_follows_the_encoder():
  from mjx_infopower.train import memory
  # The paper's encoder at 64x64: outputs 31, 14, 6, 2 px; per layer out*(c + 16 c_in) floats:
  # 961 (32 + 48) + 196 (64 + 512) + 36 (128 + 1024) + 4 (256 + 2048) = 240,464 (patches kept).
  assert memory.conv_floats(64, (32, 64, 128, 256)) == 240_464
  assert memory.conv_floats(64, (32, 64, 128, 256), patches=False) == 961 * 32 + 196 * 64 + 36 * 128 + 4 * 256
  paper = config.load(None, seeds=1)
  nwj = memory.update_activation_bytes(paper)
  assert nwj == 50 * 50 * 2 * 4 * 240_464       # ~4.8 GB per seed (XLA on CPU: ~1.9 MB a frame)
  assert memory.update_activation_bytes(config.load(None, variant="dreamer")) == int(nwj * memory.DECODER_FACTOR)
  assert memory.update_activation_bytes(config.load("debug")) < nwj / 100   # 2x8 batch, 2 small convs


def test_compiled_memory_check_refuses_before_anything_is_recorded(tmp_path, monkeypatch):
  """A config the estimate lets through, but XLA's analysis of a compiled program does not: a
  clear error before the first eval, and the new run directory is gone again."""
  from mjx_infopower.train import memory
  outer = jax.jit(lambda x: x[:, None] * x).lower(jax.ShapeDtypeStruct((512,), "float32")).compile()
  assert memory.compiled_temp_bytes(outer) >= 512 * 512 * 4      # its (not donated) output
  from mjx_infopower.train import sharding
  mesh = sharding.make_mesh(1)
  with_consts = sharding.jit_seeds_with_constants(lambda c, x: x[:, None] * c, jax.numpy.ones(512), mesh)
  assert memory.compiled_temp_bytes(with_consts.lower(jax.ShapeDtypeStruct((1, 512), "float32")).compile()) \
      >= 512 * 512 * 4                                       # the programs the loop compiles
  monkeypatch.setattr(memory, "compiled_temp_bytes", lambda exe: 2 * memory.GiB)
  cfg = config.load("debug", **{**SMALL, "memory_limit_gb": 1.0})
  run = tmp_path / "run"
  with pytest.raises(MemoryError, match="XLA's memory analysis of the compiled (iteration|evaluation) program"):
    loop.run(cfg, str(run), **_factories())
  assert not run.exists()
  # --resume of a run stopped before its first checkpoint: refused the same way, its files kept
  run.mkdir()
  (run / "config.json").write_text(cfg.to_json())
  (run / "metrics.jsonl").write_text("")
  with pytest.raises(MemoryError):
    loop.run(cfg, str(run), resume=True, **_factories())
  assert (run / "config.json").read_text() == cfg.to_json()


def test_cpu_limit_is_host_ram_shared_by_the_meshs_devices(tmp_path, monkeypatch):
  from mjx_infopower.train import memory
  cfg = config.load("debug")
  ram = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
  monkeypatch.setattr(memory, "CGROUP_LIMIT_FILES", ())
  limit, source = memory.device_limit_bytes(cfg)
  assert limit == ram and source == "host RAM"
  monkeypatch.setattr(jax, "local_devices", lambda: [jax.devices()[0]] * 4)   # 4 host devices
  for used in (2, 4):
    assert memory.device_limit_bytes(cfg, num_devices=used) == (ram // used, f"host RAM / {used} host devices")
  small = tmp_path / "memory.max"                        # a container's cgroup limit below the RAM
  small.write_text("1073741824\n")
  monkeypatch.setattr(memory, "CGROUP_LIMIT_FILES", (str(tmp_path / "missing"), str(small)))
  assert memory.device_limit_bytes(cfg, num_devices=2)[0] == 1073741824 // 2
  small.write_text("max\n")                              # cgroup v2: no limit
  assert memory.device_limit_bytes(cfg)[0] == ram

