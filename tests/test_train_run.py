"""The host loop on the fake env/agent: existing logdir refused, memory estimate refuses an oversize
run, SIGKILL after a checkpoint + --resume gives the same metrics.jsonl as an uninterrupted run
(subprocesses), corrupt / incompatible checkpoints give a clear error and overwrite nothing."""
import json
import os
import shutil
import signal
import subprocess
import sys

import jax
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
  return dict(env_factory=lambda cfg, split: FakeEnv(), agent_factory=lambda cfg, env: FakeAgent())


def drive(logdir: str, resume: bool, kill_after_iteration: int, overrides: str) -> None:
  """Subprocess entry: a fake-env run (or the real one with `_real`); SIGKILLs itself once the
  last seed's record of `kill_after_iteration` is written."""
  from mjx_infopower.train import logs
  overrides = json.loads(overrides)
  real = overrides.pop("_real", False)      # the debug preset on the real env and agent
  cfg = config.load("debug", **overrides) if real else config.load("debug", **{**SMALL, **overrides})
  if kill_after_iteration > 0:
    write = logs.RunLogger.write
    last_seed = cfg.seed + cfg.seeds - 1

    def write_then_maybe_die(self, record):
      out = write(self, record)
      if record.get("iteration") == kill_after_iteration and record.get("seed") == last_seed:
        os.kill(os.getpid(), signal.SIGKILL)
      return out

    logs.RunLogger.write = write_then_maybe_die
  loop.run(cfg, logdir, resume=resume, **({} if real else _factories()))


def _run(logdir, resume=False, kill=0, **overrides):
  code = ("import sys; from tests.test_train_run import drive; "
          "drive(sys.argv[1], sys.argv[2] == '1', int(sys.argv[3]), sys.argv[4])")
  env = {**os.environ, "PYTHONPATH": ROOT, "JAX_PLATFORMS": "cpu", "MUJOCO_GL": "osmesa",
         "PYOPENGL_PLATFORM": "osmesa",
         "JAX_COMPILATION_CACHE_DIR": os.path.join(ROOT, ".cache", "jax")}
  return subprocess.run([sys.executable, "-c", code, logdir, "1" if resume else "0", str(kill),
                         json.dumps(overrides)], cwd=ROOT, env=env, capture_output=True, text=True,
                        timeout=600)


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


@pytest.mark.slow
def test_sigkill_then_resume_real_env_debug_preset(tmp_path):
  """The same exactness check with the real env and agent (debug preset; a few minutes on 2 cores)."""
  full, cut = str(tmp_path / "full"), str(tmp_path / "cut")
  over = dict(_real=True, env_steps=240, checkpoint_every=2)   # 4 iterations after the prefill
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
  with pytest.raises(MemoryError, match=r"--seeds 0;.*--replay-capacity 0 frames \(none.*videos alone"):
    memory.check(cfg, est, est.shared_bytes, "test", 1)
