"""`mjx-infopower render`: a video and a PNG grid of exactly what the agent sees.

    mjx-infopower render --task walker-walk --distractor natural --out preview.mp4

Runs `--num-envs` environments with random actions for `--steps` agent steps in one jitted scan,
then writes `preview.mp4` (all environments tiled side by side, OpenCV VideoWriter) and
`preview.png` (one row per environment, `--grid-columns` evenly spaced steps per row). The frames
are the observations themselves (`state.obs`), upscaled with nearest-neighbour only for viewing.
The env flags are generated from `envs.EnvConfig`, so their defaults are the env's.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import numpy as np

from mjx_infopower import outputs

_SKIP = {"distractor_options"}


def _flag(name: str) -> str:
  return "--" + name.replace("_", "-")


def add_arguments(parser: argparse.ArgumentParser) -> None:
  from mjx_infopower import envs  # pylint: disable=g-import-not-at-top  (keep `--help` fast)
  parser.add_argument("--task", default="walker-walk", choices=sorted(envs.TASKS))
  parser.add_argument("--out", default="preview.mp4", help="video path; the PNG grid goes next to it")
  parser.add_argument("--num-envs", type=int, default=4)
  parser.add_argument("--steps", type=int, default=100, help="agent steps to record")
  parser.add_argument("--grid-columns", type=int, default=8, help="frames per environment in the PNG")
  parser.add_argument("--scale", type=int, default=4, help="nearest-neighbour upscaling for viewing")
  parser.add_argument("--fps", type=float, default=25.0)
  parser.add_argument("--rng-seed", type=int, default=0, help="seeds resets and random actions")
  parser.add_argument("--overwrite", action="store_true", help="replace the video and PNG if they exist")
  for f in dataclasses.fields(envs.EnvConfig):
    if f.name in _SKIP:
      continue
    if f.name == "distractor":
      parser.add_argument(_flag(f.name), default="none", choices=["none"] + [k for k in envs.pixel_env.DISTRACTORS if k],
                          help="background distractor (none: plain DMC)")
    elif f.type in (bool, "bool"):
      parser.add_argument(_flag(f.name), action=argparse.BooleanOptionalAction, default=f.default)
    else:
      kind = int if isinstance(f.default, int) else str
      parser.add_argument(_flag(f.name), type=kind, default=f.default)


def record(env, num_envs: int, steps: int, seed: int = 0) -> np.ndarray:
  """uint8 [T+1, N, H, W, 3]: observations of `num_envs` envs over `steps` random-action steps."""
  import jax  # pylint: disable=g-import-not-at-top

  def run(rng):
    k_reset, k_act = jax.random.split(rng)
    state = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))
    actions = jax.random.uniform(k_act, (steps, num_envs, env.action_size), minval=-1.0, maxval=1.0)
    def body(s, a):
      s = jax.vmap(env.step)(s, a)
      return s, s.obs
    _, obs = jax.lax.scan(body, state, actions)
    return jax.numpy.concatenate([state.obs[None], obs], axis=0)

  return np.asarray(jax.jit(run)(jax.random.PRNGKey(seed)))


def tile(frames: np.ndarray, scale: int) -> np.ndarray:
  """[N, H, W, 3] -> [H*scale, N*W*scale + gaps, 3], white 1-pixel gaps between tiles."""
  big = frames.repeat(scale, axis=1).repeat(scale, axis=2)
  gap = np.full((big.shape[1], 1, 3), 255, np.uint8)
  parts = []
  for i, f in enumerate(big):
    parts += ([gap] if i else []) + [f]
  return np.concatenate(parts, axis=1)


def grid(obs: np.ndarray, columns: int, scale: int) -> np.ndarray:
  """[T, N, H, W, 3] -> one row per env, `columns` evenly spaced frames per row."""
  T = obs.shape[0]
  idx = np.linspace(0, T - 1, min(columns, T)).round().astype(int)
  rows = [tile(obs[idx, n], scale) for n in range(obs.shape[1])]
  gap = np.full((1, rows[0].shape[1], 3), 255, np.uint8)
  out = []
  for i, r in enumerate(rows):
    out += ([gap] if i else []) + [r]
  return np.concatenate(out, axis=0)


def main(args: argparse.Namespace) -> int:
  """Writes the video and the PNG grid; a bad setting (an empty video folder, an existing output
  without --overwrite) is one line on stderr and exit status 2."""
  try:
    return _main(args)
  except (ValueError, FileNotFoundError, FileExistsError) as e:
    print(f"mjx-infopower render: error: {e}", file=sys.stderr)
    return 2


def _main(args: argparse.Namespace) -> int:
  import cv2  # pylint: disable=g-import-not-at-top
  from mjx_infopower import envs  # pylint: disable=g-import-not-at-top
  if args.num_envs < 1 or args.steps < 1 or args.scale < 1:
    raise ValueError("--num-envs, --steps and --scale must be >= 1")
  png = os.path.splitext(args.out)[0] + ".png"
  outputs.refuse_existing(args.overwrite, args.out, png)
  overrides = {f.name: getattr(args, f.name) for f in dataclasses.fields(envs.EnvConfig) if f.name not in _SKIP}
  if overrides["distractor"] == "none":
    overrides["distractor"] = None
  env = envs.make(args.task, **overrides)
  obs = record(env, args.num_envs, args.steps, args.rng_seed)
  from mjx_infopower.train import logs  # pylint: disable=g-import-not-at-top  (the trainer's mp4 writer)
  logs.write_video(args.out, np.stack([tile(o, args.scale) for o in obs]), args.fps, scale=1)  # makes the dir
  if not cv2.imwrite(png, cv2.cvtColor(grid(obs, args.grid_columns, args.scale), cv2.COLOR_RGB2BGR)):
    raise RuntimeError(f"OpenCV could not write {png!r}")
  print(f"{args.task} distractor={overrides['distractor']}: {obs.shape[0]} frames x {args.num_envs} envs "
        f"of {obs.shape[2]}x{obs.shape[3]} -> {args.out}, {png}")
  return 0
