"""The paper's DeepMind Control tasks as batched pixel environments (docs/INTERFACES.md, envs).

    env = envs.make("walker-walk", image_size=64, action_repeat=2, distractor="natural")
    state = env.reset(rng)            # State: data, obs uint8[H,W,3], reward, done, metrics, info
    state = env.step(state, action)   # action in [-1, 1]^A; pure, jit/vmap-able

`TASKS` maps the names the field uses to their specs (tasks.py); physics from MuJoCo Playground's
DMC ports, quadruped ported from dm_control (quadruped.py); one agent step = action_repeat control
steps + one rendered, composited 64x64 frame (pixel_env.py).
"""

from __future__ import annotations

import dataclasses
import functools

from mjx_infopower.envs import pixel_env
from mjx_infopower.envs import tasks
from mjx_infopower.envs.pixel_env import EnvConfig, PixelEnv, State  # noqa: F401  (types)

TASKS = tasks.TASKS


@functools.lru_cache(maxsize=None)
def _physics(name: str, contacts: str) -> tasks.TaskPhysics:
  return tasks.build(tasks.get_spec(name), contacts=contacts)


def default_config() -> EnvConfig:
  return EnvConfig()


def make(task: str, **overrides) -> PixelEnv:
  """Build the pixel env of `task` (host side, seconds). Overrides: the fields of `EnvConfig`.

  Raises ValueError naming the problem for an unknown task, unknown override or bad value.
  """
  spec = tasks.get_spec(task)
  known = {f.name for f in dataclasses.fields(EnvConfig)}
  unknown = sorted(set(overrides) - known)
  if unknown:
    raise ValueError(f"unknown env overrides {unknown}; known: {sorted(known)}")
  if isinstance(overrides.get("distractor_options"), dict):
    overrides["distractor_options"] = tuple(sorted(overrides["distractor_options"].items()))
  config = dataclasses.replace(default_config(), **overrides)
  contacts = config.contacts if spec.playground is None else "pruned"  # one model elsewhere
  return pixel_env.PixelEnv(_physics(spec.name, contacts), config)
