"""CLI: flags generated from TrainConfig, and a debug-preset run end to end with the real env and
agent (subprocess): run directory contents, progress on the console, existing logdir refused."""
import argparse
import glob
import json
import os
import subprocess
import sys

import pytest

from mjx_infopower import cli as top_cli
from mjx_infopower.train import cli
from mjx_infopower.train import config

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _parse(argv):
  p = argparse.ArgumentParser()
  cli.add_arguments(p)
  return cli.config_from_args(p.parse_args(argv))


def test_flags_come_from_the_config_dataclass():
  cfg = _parse(["--logdir", "x", "--task", "walker-walk", "--seeds", "2", "--per-seed", "c0=100,1000",
                "--agent", "deter=32", "--no-video", "--env-steps", "5000"])
  assert cfg.task == "walker-walk" and cfg.seeds == 2 and cfg.env_steps == 5000 and not cfg.video
  assert cfg.per_seed == {"c0": [100, 1000]} and cfg.agent == {"deter": 32}
  assert _parse(["--logdir", "x"]) == config.TrainConfig()            # paper defaults
  debug = _parse(["--logdir", "x", "--preset", "debug", "--batch-size", "3"])
  assert debug.batch_size == 3 and debug.updates_per_iter == config.PRESETS["debug"]["updates_per_iter"]


def test_agent_flags_merge_into_the_presets_agent_and_the_resumed_runs(tmp_path):
  """--agent on top of a preset's agent dict changes only its keys (it replaced the whole dict:
  `--preset debug --agent scan_unroll=5` was a paper-size agent); likewise on --resume."""
  tiny = config.PRESETS["debug"]["agent"]
  debug = _parse(["--logdir", "x", "--preset", "debug", "--agent", "scan_unroll=5", "--agent", "units=8"])
  assert debug.agent == {**tiny, "scan_unroll": 5, "units": 8}
  stream = _parse(["--logdir", "x", "--preset", "stream", "--agent", "hoist_scan_grads=false"])
  assert stream.streaming and stream.eval_in_stream and stream.envs_per_seed == 16
  assert stream.agent == {"compute_dtype": "bfloat16", "scan_unroll": 15, "hoist_scan_grads": False}
  assert stream.updates_per_iter == 100 and stream.batch_size == 50     # the paper's, as defaults
  logdir = tmp_path / "run"
  logdir.mkdir()
  (logdir / "config.json").write_text(debug.to_json())
  resumed = _parse(["--logdir", str(logdir), "--resume", "--agent", "units=16"])
  assert resumed.json_dict() == {**debug.json_dict(), "agent": {**debug.json_dict()["agent"], "units": 16}}


def test_key_value_overrides_parse_and_bad_items_name_the_flag():
  assert cli.parse_overrides(["a=1", "b=lax", "c=[1, 2]", "d=x=y"]) == {
      "a": 1, "b": "lax", "c": [1, 2], "d": "x=y"}
  with pytest.raises(ValueError, match=r"--set expects KEY=VALUE, got 'oops'"):
    cli.parse_overrides(["a=1", "oops"])
  with pytest.raises(ValueError, match=r"--agent expects KEY=VALUE, got 'deter'"):
    _parse(["--logdir", "x", "--agent", "deter"])
  with pytest.raises(ValueError, match=r"--per-seed expects KEY=V1,V2,..., got 'c0'"):
    _parse(["--logdir", "x", "--per-seed", "c0"])


def test_distractor_names_are_the_envs_and_a_bad_one_is_refused_as_the_cli_spells_them():
  from mjx_infopower.envs import pixel_env
  assert set(config.DISTRACTORS) == {d or "none" for d in pixel_env.DISTRACTORS}
  with pytest.raises(ValueError, match=r"distractor must be one of natural, .*, none, got 'bogus'"):
    _parse(["--logdir", "x", "--distractor", "bogus"])


def test_bad_variant_or_agent_override_is_a_config_error():
  with pytest.raises(ValueError, match=r"config.variant: unknown agent variant 'foo'"):
    _parse(["--logdir", "x", "--variant", "foo"])
  with pytest.raises(ValueError, match=r"--agent.*AgentConfig.deter must be int, got 'abc'"):
    _parse(["--logdir", "x", "--agent", "deter=abc"])
  with pytest.raises(ValueError, match=r"--agent.*unknown AgentConfig fields: \['bogus'\]"):
    _parse(["--logdir", "x", "--agent", "bogus=1"])


def test_resume_takes_the_runs_config_json_and_its_compile_level(tmp_path):
  """`train --logdir X --resume` alone continues the run as configured (config.json), with the
  flags given on top; the checkpoint's -O0 (--fast-compile) is kept so it continues bit for bit."""
  run = tmp_path / "run"
  run.mkdir()
  saved = config.load("debug", seeds=2, distractor="natural")
  (run / "config.json").write_text(saved.to_json())
  assert _parse(["--logdir", str(run), "--resume"]).to_json() == saved.to_json()   # (lists for tuples)
  assert _parse(["--logdir", str(run), "--resume", "--env-steps", "300"]).to_json() == config.load(
      "debug", seeds=2, distractor="natural", env_steps=300).to_json()
  assert _parse(["--logdir", str(run)]) == config.TrainConfig()          # not resuming: the flags
  assert _parse(["--logdir", str(tmp_path / "none"), "--resume"]) == config.TrainConfig()
  (run / "config.json").write_text("{trunc")
  with pytest.raises(ValueError, match="config.json is unreadable"):
    _parse(["--logdir", str(run), "--resume"])
  assert cli.checkpointed_fast_compile(str(run)) is None                  # no checkpoint yet
  meta_dir = run / "checkpoints" / "iter_00000003"
  meta_dir.mkdir(parents=True)
  meta = {"iteration": 3, "env_steps": 60, "config": {}, "xla_flags": ""}
  (meta_dir / "meta.json").write_text(json.dumps(meta))
  assert cli.checkpointed_fast_compile(str(run)) is False
  meta["xla_flags"] = "--xla_backend_optimization_level=0"
  (meta_dir / "meta.json").write_text(json.dumps(meta))
  assert cli.checkpointed_fast_compile(str(run)) is True
  with pytest.raises(ValueError, match="only used with distractor 'natural'"):
    _parse(["--logdir", "x", "--preset", "debug", "--video-dir", "clips"])


def test_a_run_from_before_a_changed_agent_default_resumes_with_the_defaults_it_ran_with(tmp_path):
  """empowerment_center became the variants' default in the thirty-fifth session; a config.json
  (or checkpoint) written before has no `agent_defaults`, reads as revision 1 and so resumes
  uncentred, while a new run is centred (and revisions 1 and 2 run without value_once, the
  fiftieth session's default, 1 to 3 without trim_last_reward, the fifty-first's). A checkpoint
  of revision 1 against a config of the newest revision is refused naming the field."""
  from mjx_infopower.agents import config as agents_config
  from mjx_infopower.train import checkpoint
  def center(cfg):
    return agents_config.load(cfg.variant, cfg.agent_overrides()).empowerment_center
  run = tmp_path / "run"
  run.mkdir()
  old = config.load("debug").json_dict()
  del old["agent_defaults"]
  (run / "config.json").write_text(json.dumps(old))
  resumed = _parse(["--logdir", str(run), "--resume"])
  assert resumed.agent_defaults == 1 and center(resumed) is False
  assert config.TrainConfig.from_saved(old) == resumed
  assert center(_parse(["--logdir", str(run), "--resume", "--agent", "empowerment_center=true"]))
  fresh = config.load("debug")
  assert fresh.agent_defaults == 4 and center(fresh) is True
  assert center(config.load("debug", variant="dreamer")) is False       # no policy bonus
  # value_once (fiftieth session; revision 3): revisions 1 and 2 resume with Dreamer's two forwards
  once = lambda cfg: agents_config.load(cfg.variant, cfg.agent_overrides()).value_once
  assert once(resumed) is False and once(config.load("debug", agent_defaults=2)) is False
  assert once(fresh) is True
  # trim_last_reward (fifty-first session; revision 4): revisions 1 to 3 resume untrimmed
  trim = lambda cfg: agents_config.load(cfg.variant, cfg.agent_overrides()).trim_last_reward
  assert [trim(config.load("debug", agent_defaults=r)) for r in (1, 2, 3, 4)] == [False] * 3 + [True]
  assert trim(resumed) is False and trim(fresh) is True
  with pytest.raises(checkpoint.CheckpointError, match="agent_defaults: checkpoint 1 vs now 4"):
    checkpoint.check_config({"config": old, "capacity": 7}, fresh, "ck", 7)
  with pytest.raises(ValueError, match="config.agent_defaults must be one of"):
    config.load("debug", agent_defaults=5)


def test_fast_compile_flags_default_to_the_debug_preset_and_keep_an_explicit_level():
  lvl = "--xla_backend_optimization_level"
  assert cli.fast_compile_flags("", "debug", None) == f"{lvl}=0"
  assert cli.fast_compile_flags("--xla_dump_to=/d", "debug", None) == f"--xla_dump_to=/d {lvl}=0"
  assert cli.fast_compile_flags(f"{lvl}=3", "debug", None) is None      # the user's level wins
  assert cli.fast_compile_flags("", "debug", False) is None
  assert cli.fast_compile_flags("", "cpu-demo", None) is None and cli.fast_compile_flags("", None, None) is None
  assert cli.fast_compile_flags("", None, True) == f"{lvl}=0"
  assert cli.fast_compile_flags(f"{lvl}=0", None, True) is None
  with pytest.raises(ValueError, match="sets another level"):
    cli.fast_compile_flags(f"{lvl}=2", None, True)


def test_compile_cache_dir_precedence(tmp_path, capsys):
  resolve = top_cli.compile_cache_dir
  env = {"JAX_COMPILATION_CACHE_DIR": "/env/jax", "XDG_CACHE_HOME": "/xdg", "HOME": "/home/u"}
  assert resolve(None, True, env) == (None, False)                   # --no-compile-cache wins
  assert resolve("/flag/c", True, env) == (None, False)
  assert resolve("/flag/c", False, env) == ("/flag/c", False)         # then --compile-cache
  assert resolve(None, False, env) == ("/env/jax", False)             # then JAX's own variable
  assert resolve(None, False, {**env, "JAX_COMPILATION_CACHE_DIR": ""}) == ("/xdg/mjx_infopower/jax", True)
  path, default = resolve(None, False, {})
  assert default and path.endswith(os.path.join(".cache", "mjx_infopower", "jax"))
  # applied in a fresh process (this one's cache is conftest's): only our default gets the limit
  code = ("import argparse, jax; from mjx_infopower import cli; a = argparse.Namespace(compile_cache={!r}, "
          "no_compile_cache={!r}); print(cli.configure_compile_cache(a), jax.config.jax_compilation_cache_dir, "
          "jax.config.jax_compilation_cache_max_size, jax.config.jax_enable_compilation_cache)")
  env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
  env.update(XDG_CACHE_HOME=str(tmp_path), PYTHONPATH=ROOT)
  run = lambda flag, off: subprocess.run([sys.executable, "-c", code.format(flag, off)], env=env, cwd=ROOT,
                                         capture_output=True, text=True, timeout=120).stdout.split()
  default = str(tmp_path / "mjx_infopower" / "jax")
  assert run(None, False) == [default, default, str(top_cli.DEFAULT_CACHE_MAX_BYTES), "True"]
  mine = str(tmp_path / "mine")
  assert run(mine, False) == [mine, mine, "-1", "True"] and os.path.isdir(mine)
  assert run(mine, True)[0] == "None" and run(mine, True)[-1] == "False"
  with pytest.raises(SystemExit) as e:                                # a directory it cannot create
    top_cli.main(["render", "--compile-cache", "/proc/no-such-dir/c", "--out", str(tmp_path / "v.mp4")])
  err = capsys.readouterr().err
  assert e.value.code == 2 and "cannot use the compilation cache directory" in err and "/proc/no-such-dir" in err, err
  p = argparse.ArgumentParser()
  top_cli.add_compile_cache_arguments(p)
  a = p.parse_args(["--compile-cache", "c", "--no-compile-cache"])
  assert a.compile_cache == "c" and a.no_compile_cache


def test_debug_preset_end_to_end(tmp_path):
  logdir = str(tmp_path / "run")
  # conftest's -O0 taken out of XLA_FLAGS: the debug preset's --fast-compile default puts it back
  # (and raises if importing the training code had already started JAX's backends)
  flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split()
                   if not f.startswith("--xla_backend_optimization_level"))
  env = {**os.environ, "PYTHONPATH": ROOT, "JAX_PLATFORMS": "cpu", "MUJOCO_GL": "osmesa", "XLA_FLAGS": flags,
         "PYOPENGL_PLATFORM": "osmesa", "JAX_COMPILATION_CACHE_DIR": os.path.join(ROOT, ".cache", "jax")}
  cmd = [sys.executable, "-m", "mjx_infopower.cli", "train", "--preset", "debug", "--logdir", logdir]
  r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
  assert r.returncode == 0, r.stderr[-4000:]
  assert "[train] fast compile: XLA_FLAGS=" in r.stdout, r.stdout[:2000]
  assert f"[train] compile cache: {env['JAX_COMPILATION_CACHE_DIR']}" in r.stderr, r.stderr[:2000]
  assert "ETA" in r.stdout and "fps" in r.stdout and "eval/return" in r.stdout, r.stdout[-2000:]
  cfg = json.load(open(os.path.join(logdir, "config.json")))
  assert cfg["task"] == config.PRESETS["debug"]["task"]
  recs = [json.loads(line) for line in open(os.path.join(logdir, "metrics.jsonl"))]
  train = [r for r in recs if r["iteration"] > 0]
  assert len(train) >= 3
  for key in ("seed", "env_steps", "train/return", "dual/lambda", "fps"):
    assert all(key in r for r in train), key
  assert any(k.startswith("loss/") for k in train[0]), sorted(train[0])
  assert any("eval/return" in r and "sim" in r for r in train)
  assert os.path.getsize(os.path.join(logdir, "curves.png")) > 1000
  assert glob.glob(os.path.join(logdir, "videos", "*.mp4"))
  assert glob.glob(os.path.join(logdir, "checkpoints", "iter_*", "meta.json"))
  assert glob.glob(os.path.join(logdir, "tensorboard", "*"))
  assert json.load(open(os.path.join(logdir, "summary.json")))["finished"]
  # the same logdir again, without --resume: refused, nothing touched
  before = open(os.path.join(logdir, "metrics.jsonl")).read()
  r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
  assert r.returncode == 2 and "already exists" in r.stderr, (r.returncode, r.stderr[-2000:])
  assert open(os.path.join(logdir, "metrics.jsonl")).read() == before
