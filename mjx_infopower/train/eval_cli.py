"""`mjx-infopower eval`: evaluate a trained run's checkpoint, under its own settings or others.

    mjx-infopower eval --logdir runs/x                                  # newest checkpoint, as trained
    mjx-infopower eval --logdir runs/x --distractor shifted-agent --episodes 10
    mjx-infopower eval --logdir runs/x --level 1 --checkpoint 50 --video-dir ~/kinetics
    mjx-infopower eval --logdir runs/x-policy      # an export (`mjx-infopower export`): params only

It restores only the agent's part of the checkpoint (not the replay), builds the eval env from the
run's config with the given overrides (distractor, level, grayscale, video folder, split), runs
`--episodes` episodes per seed in parallel with the deterministic policy (all seeds in one vmapped
program, as in training) and writes `<logdir>/evals/<name>.json` (per-seed and per-episode returns,
`sim`, what was evaluated and how) plus an mp4 of seed 0's first episode next to it. The run's own
files are never touched; an existing output is refused unless `--overwrite`.

With no overrides and `--eval-seed 0` the keys are the ones the training loop's evaluation drew at
that iteration, so `eval/return` and `sim` reproduce the run's logged values (tested).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

from mjx_infopower import outputs
from mjx_infopower.train import checkpoint
from mjx_infopower.train import cli
from mjx_infopower.train import config as config_lib
from mjx_infopower.train import export


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--logdir", required=True, help="run directory written by `mjx-infopower train`")
  parser.add_argument("--checkpoint", default="latest",
                      help="iteration of the checkpoint to evaluate, or 'latest' (default)")
  parser.add_argument("--distractor", default=None,
                      help="natural | procedural | agent | shifted-agent | none (default: the run's)")
  parser.add_argument("--level", type=int, default=None, help="distractor level 1-3 for every seed "
                      "(default: each seed's level in the run)")
  parser.add_argument("--grayscale", action=argparse.BooleanOptionalAction, default=None,
                      help="grayscale distractor videos (default: the run's)")
  parser.add_argument("--video-dir", default=None, help="folder of distractor videos (default: the run's)")
  parser.add_argument("--split", choices=("test", "train"), default="test",
                      help="video split to evaluate on (default test, the held-out videos, as in training)")
  parser.add_argument("--episodes", type=int, default=None,
                      help="episodes per seed, run in parallel (default: the run's eval_episodes)")
  parser.add_argument("--eval-seed", type=int, default=0,
                      help="0 = the keys the run's own evaluation used at that iteration; others draw new "
                      "videos, start frames and initial states")
  parser.add_argument("--out", default=None, help="output JSON (default <logdir>/evals/<name>.json)")
  parser.add_argument("--video", action=argparse.BooleanOptionalAction, default=True,
                      help="write an mp4 of seed 0's first episode next to the JSON")
  parser.add_argument("--overwrite", action="store_true", help="replace an output that already exists")


def checkpoint_path(logdir: str, which: str) -> tuple[str, dict]:
  """(path, meta) of checkpoint `which` ('latest' or an iteration number) of the run in `logdir`."""
  if not os.path.isdir(logdir):
    raise FileNotFoundError(f"logdir {logdir} does not exist")
  if export.is_export(logdir):                 # `mjx-infopower export`'s output: one iteration
    return logdir, export.read_meta(logdir, which)
  if which == "latest":
    return checkpoint.find(logdir)
  try:
    it = int(which)
  except ValueError:
    raise ValueError(f"--checkpoint must be an iteration number or 'latest', got {which!r}") from None
  return checkpoint.find(logdir, it)


def run_config(path: str, meta: dict) -> config_lib.TrainConfig:
  """The run's config from the meta of the checkpoint or export at `path` (checkpoint_path's),
  checked; CheckpointError naming `path` when it is unusable."""
  try:
    return config_lib.TrainConfig.from_saved(meta["config"]).check()
  except (KeyError, TypeError, ValueError) as e:
    raise checkpoint.CheckpointError(f"checkpoint {path} has an unusable config: {e}") from e


def eval_config(cfg: config_lib.TrainConfig, args) -> config_lib.TrainConfig:
  """The run's config with the evaluation overrides (checked like any config)."""
  over = {}
  for name in ("distractor", "grayscale", "video_dir"):
    value = getattr(args, name)
    if value is not None:
      over[name] = value
  if args.episodes is not None:
    over["eval_episodes"] = args.episodes
  if args.level is not None:
    over["level"] = args.level
  return dataclasses.replace(cfg, **over).check()


def seed_levels(cfg: config_lib.TrainConfig) -> list[int]:
  """Each seed's distractor level in the run (per_seed's, else the config's)."""
  return [int(x) for x in cfg.per_seed.get("level", [cfg.level] * cfg.seeds)]


def _levels(cfg: config_lib.TrainConfig, args) -> list[int]:
  """Each seed's distractor level in the evaluation: --level, else the run's (per seed)."""
  if args.level is not None:
    return [args.level] * cfg.seeds
  return seed_levels(cfg)


def restore_agent(path: str, cfg: config_lib.TrainConfig, env, eval_env, agent, mesh) -> dict:
  """{"agent": TrainState, "rng": keys} of the checkpoint at `path`, every leaf laid out over
  `mesh`'s seed axis; the replay is not read."""
  import jax

  from mjx_infopower.train import program
  from mjx_infopower.train import sharding

  sh = sharding.seed_sharding(mesh)
  keys = sharding.put(program.seed_keys(cfg), sh)
  laid_out = lambda tree: jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh), tree)
  # RunState.agent is agent.init's state (per-seed hparams keep its shapes), RunState.rng a key
  # like the seed keys: their shapes without tracing init_fn, whose prefill traces the env (~11 s
  # of a 47 s CPU eval); the whole state's shapes only for an orbax without partial restore
  fields = {"agent": laid_out(jax.eval_shape(jax.vmap(agent.init), keys)), "rng": laid_out(keys)}

  def whole_state():
    init_fn = program.make_phases(cfg, env, eval_env, agent)["init"]
    hp = sharding.put(program.per_seed_hparams(cfg), sh)
    return laid_out(jax.eval_shape(sharding.jit_seeds(init_fn, mesh), keys, hp))
  return checkpoint.restore_fields(path, fields, whole_state)


def restore_policy(path: str, cfg: config_lib.TrainConfig, env, eval_env, agent, mesh) -> dict:
  """{"params": the seeds' parameters, "rng": their keys} from the checkpoint or export at `path`
  (checkpoint_path's), laid out over `mesh`'s seed axis."""
  import jax
  if export.is_export(path):
    one_seed = jax.eval_shape(agent.init, jax.random.PRNGKey(0)).params
    return export.read(path, one_seed, mesh)
  state = restore_agent(path, cfg, env, eval_env, agent, mesh)
  return {"params": state["agent"].params, "rng": state["rng"]}


def output_name(iteration: int, cfg: config_lib.TrainConfig, args) -> str:
  levels = _levels(cfg, args)
  level = f"L{levels[0]}" if len(set(levels)) == 1 else "Lper-seed"
  parts = [f"iter_{iteration:08d}", cfg.distractor]
  if cfg.distractor != "none":
    parts.append(level)
    if cfg.grayscale:
      parts.append("gray")
    if args.video_dir is not None:
      parts.append("videos-" + (os.path.basename(os.path.normpath(args.video_dir)) or "root"))
  parts += [args.split, f"{cfg.eval_episodes}ep"]
  if args.eval_seed:
    parts.append(f"seed{args.eval_seed}")
  return "_".join(parts)


def run(args, env_factory=None, agent_factory=None) -> dict:
  """Evaluates the checkpoint; returns the result dict (also written as JSON)."""
  import jax
  import numpy as np

  from mjx_infopower.train import evaluate
  from mjx_infopower.train import logs
  from mjx_infopower.train import program
  from mjx_infopower.train import sharding

  env_factory = env_factory or program.make_env
  agent_factory = agent_factory or program.make_agent
  path, meta = checkpoint_path(args.logdir, args.checkpoint)
  cfg = run_config(path, meta)
  ecfg = eval_config(cfg, args)

  env = env_factory(cfg, program.collect_split(cfg))
  eval_env = env_factory(ecfg, args.split)
  agent = agent_factory(cfg, env)
  if eval_env.action_size != env.action_size:
    raise ValueError(f"the eval env's action size {eval_env.action_size} differs from the run's "
                     f"{env.action_size}")
  L = cfg.episode_len(env.episode_length)

  mesh = sharding.make_mesh(cfg.seeds)
  sh = sharding.seed_sharding(mesh)
  state = restore_policy(path, cfg, env, eval_env, agent, mesh)
  levels = np.asarray(_levels(cfg, args), np.int32)

  def one_seed(constants, params, rng, level):
    rng = program.eval_key(rng)                           # the training loop's evaluation key
    if args.eval_seed:
      rng = jax.random.fold_in(rng, args.eval_seed)
    return evaluate.evaluate(ecfg, program.with_env_constants(eval_env, constants), agent, params, rng,
                             level, L, per_episode=True)

  t0 = time.time()
  # the videos as an input, as in training (not a constant compiled into the program)
  eval_v = sharding.jit_seeds_with_constants(one_seed, program.env_constants(eval_env), mesh)
  out = sharding.to_host(eval_v(state["params"], state["rng"], sharding.put(levels, sh)))
  seconds = time.time() - t0
  iteration = int(meta["iteration"])
  json_path = args.out or default_out(args)
  returns = np.asarray(out["eval/return"], np.float64)
  result = {
      "checkpoint": os.path.abspath(path), "iteration": iteration, "env_steps": int(meta["env_steps"]),
      "task": cfg.task, "variant": cfg.variant,
      "trained_with": {k: getattr(cfg, k) for k in ("distractor", "level", "grayscale", "video_dir")},
      "evaluated_with": {"distractor": ecfg.distractor, "levels": levels.tolist(),
                         "grayscale": ecfg.grayscale, "video_dir": ecfg.video_dir, "split": args.split,
                         "episodes": ecfg.eval_episodes, "eval_seed": args.eval_seed},
      "per_seed": [{"seed": cfg.seed + i, "eval/return": float(returns[i]), "sim": float(out["sim"][i]),
                    "episode_returns": [float(x) for x in out["eval/episode_returns"][i]]}
                   for i in range(cfg.seeds)],
      "eval/return_mean": float(returns.mean()), "eval/return_std": float(returns.std()),
      "sim_mean": float(np.mean(out["sim"])), "seconds": seconds,
  }
  os.makedirs(os.path.dirname(os.path.abspath(json_path)), exist_ok=True)
  tmp = json_path + ".tmp"
  with open(tmp, "w") as f:
    json.dump(result, f, indent=1)
  os.replace(tmp, json_path)
  if args.video:
    result["video"] = logs.write_video(os.path.splitext(json_path)[0] + ".mp4", out["frames"][0], fps=25)
  print(f"[eval] {cfg.task} / {cfg.variant}, checkpoint iteration {iteration} ({meta['env_steps']} env "
        f"steps), evaluated on {ecfg.distractor} ({args.split} split), {ecfg.eval_episodes} episode(s) "
        f"x {cfg.seeds} seed(s) in {seconds:.1f}s")
  for rec in result["per_seed"]:
    print(f"  seed {rec['seed']}: return {rec['eval/return']:.1f}  sim {rec['sim']:.3f}")
  print(f"  mean return {result['eval/return_mean']:.1f} ± {result['eval/return_std']:.1f} over seeds; "
        f"wrote {json_path}", flush=True)
  return result


def default_out(args) -> str:
  """<logdir>/evals/<name>.json, named from the checkpoint's meta and the overrides (reads only
  meta.json, so an existing output is refused before any work)."""
  _, meta = checkpoint_path(args.logdir, args.checkpoint)
  cfg = eval_config(config_lib.TrainConfig.from_saved(meta["config"]), args)
  return os.path.join(args.logdir, "evals", output_name(int(meta["iteration"]), cfg, args) + ".json")


def main(args: argparse.Namespace, env_factory=None, agent_factory=None) -> int:
  try:
    args.out = args.out or default_out(args)
    outputs.refuse_existing(args.overwrite, args.out,
                            os.path.splitext(args.out)[0] + ".mp4" if args.video else None)
    run(args, env_factory, agent_factory)
  except cli.USER_ERRORS as e:
    print(f"mjx-infopower eval: error: {e}", file=sys.stderr)
    return 2
  return 0
