"""Pixel environment: physics + action repeat + one rendered, composited frame per agent step.

`PixelEnv.reset(rng) -> State` and `PixelEnv.step(state, action) -> State` are pure and work under
`jit`, `vmap` and nested `vmap` (docs/INTERFACES.md, envs). `State` is Playground's (brax-style:
data, obs, reward, done, metrics, info; `pipeline_state` is brax's name for `data`), so
Playground's and brax's wrappers apply: `envs.make(task, time_limit=False)` leaves the episode's
end to their EpisodeWrapper (which sets `truncation`); `info["agent_steps"]` counts this env's
agent steps (brax's wrapper keeps its own `info["steps"]`).

One agent step = `action_repeat` control steps of `n_substeps` physics substeps each (the reward is
the sum over the control steps, each evaluated on the kinematics *after* that control step, as
dm_control does), then one render of the state the agent is in and one composite.

Auto-reset: the step after the one that returned `done=1` starts a new episode (reward 0, action
ignored, `info["first"]=True`). It costs no reset and no second render: the next episode's initial
state is *sampled* every step (a few random numbers) and swapped into the state fields of `data`
(qpos, qvel, act, mocap, time, warm start: a select over a few hundred floats) before the step's
final kinematics pass, so the one render of the step draws whichever state the agent ends up in.
Under `vmap` the physics of the (discarded) stepped state is computed as well, as in any batched
auto-reset. Two exceptions keep the per-step cost at that: finger and ball_in_cup reject
penetrating initial states (dm_control), so they keep a spare initial state in `info` and refill it
with one candidate + one kinematics/collision pass per step; cheetah's initial state needs 200
settling substeps, so its auto-reset reuses a settled state drawn at `reset` (brax's
AutoResetWrapper behaviour). `reset` itself always draws fresh ones. The trainer calls `reset`
per episode and does not rely on auto-reset.
"""

from __future__ import annotations

import copy
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
from flax import struct
from mujoco import mjx
from mujoco_playground._src import mjx_env

from mjx_infopower import render as render_lib
from mjx_infopower.envs import initial_states
from mjx_infopower.envs import physics
from mjx_infopower.envs import tasks

@struct.dataclass
class State(mjx_env.State):
  """Playground's `mjx_env.State` (simulator state in `data`) that also answers to brax's name
  for it, `pipeline_state`: brax's AutoResetWrapper reads and replaces that one."""

  @property
  def pipeline_state(self) -> mjx.Data:
    return self.data


def _replace(self, **updates) -> State:
  if "pipeline_state" in updates:
    updates["data"] = updates.pop("pipeline_state")
  return dataclasses.replace(self, **updates)


State.replace = _replace     # after the decorator, which installs its own `replace`
DISTRACTORS = (None, "natural", "procedural", "agent", "shifted-agent")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  """Overrides accepted by `envs.make(task, **overrides)`; defaults reproduce the paper."""
  image_size: int = 64             # H = W (static)
  action_repeat: int = 2           # control steps per agent step (static)
  distractor: str | None = None    # None | "natural" | "procedural" | "agent" | "shifted-agent"
  video_dir: str | None = None     # videos for "natural" (None: procedural videos)
  level: int = 3                   # distractor level 1, 2, 3 (window 32, 40, 64 px at 64x64)
  grayscale: bool = False          # grey distractor videos (Kinetics setting, Table 2)
  shadows: bool = True             # renderer shadow rays (as MuJoCo draws them); False is ~1.6x
                                   # faster to render on an H100 (BENCHMARKS.md)
  render_impl: str = "auto"        # render.IMPLS: "auto" ("fused" on GPU, "xla" elsewhere); "xla";
                                   # "pallas" (ray passes as kernels); "fused" (whole frame)
                                   # (kernels/raytrace.py, render_fused.py; for GPU: interpreted, slow, on CPU)
  render_kernel_unroll: bool | None = None  # "fused": inline every primitive in the kernel (None:
                                   # on a GPU for scenes of <= 16 primitives, so not quadruped's
                                   # 23); False rolls them (smaller for Triton to compile)
  split: str = "train"             # distractor video split: "train" | "test" | "all" | "train+test"
                                   # (both; `reset(rng, split=0 | 1)` picks one per env)
  seed: int = 0                    # seeds the distractor videos and their split
  distractor_options: tuple = ()   # extra (key, value) pairs for distractors.make
  time_limit: bool = True          # done=1 after the 1000-control-step episode; False for brax's
                                   # / Playground's EpisodeWrapper, which ends episodes itself
  contacts: str = "pruned"         # quadruped: "pruned" (never-touching self pairs excluded,
                                   # envs/quadruped.py) | "full" (dm_control's exact model);
                                   # the other tasks have one model and ignore it

  def __post_init__(self):
    if not isinstance(self.image_size, int) or self.image_size < 8:
      raise ValueError(f"image_size must be an int >= 8, got {self.image_size!r}")
    if not isinstance(self.action_repeat, int) or self.action_repeat < 1:
      raise ValueError(f"action_repeat must be an int >= 1, got {self.action_repeat!r}")
    if tasks.EPISODE_CONTROL_STEPS % self.action_repeat:
      raise ValueError(f"action_repeat {self.action_repeat} does not divide the "
                       f"{tasks.EPISODE_CONTROL_STEPS}-step episode")
    if self.distractor not in DISTRACTORS:
      raise ValueError(f"distractor must be one of {DISTRACTORS}, got {self.distractor!r}")
    if self.level not in (1, 2, 3):
      raise ValueError(f"level must be 1, 2 or 3, got {self.level!r}")
    if self.render_impl not in render_lib.IMPLS:
      raise ValueError(f"render_impl must be one of {render_lib.IMPLS}, got {self.render_impl!r}")
    if self.contacts not in ("pruned", "full"):
      raise ValueError(f"contacts must be 'pruned' or 'full', got {self.contacts!r}")


class PixelEnv:
  """A task rendered to uint8 [H, W, 3] observations. Static: models, renderer, distractor."""

  def __init__(self, task: tasks.TaskPhysics, config: EnvConfig):
    self._task = task
    self._config = config
    self._template = mjx.make_data(task.mjx_model)
    size = config.image_size
    self._renderer = render_lib.make_renderer(task.mj_model, camera=task.spec.camera, height=size, width=size,
                                              shadows=config.shadows, impl=config.render_impl,
                                              kernel_unroll=config.render_kernel_unroll)
    self._distractor = None
    if config.distractor is not None:
      from mjx_infopower import distractors  # pylint: disable=g-import-not-at-top  (imports envs)
      self._distractor = distractors.make(
          config.distractor, image_size=size, task=task.spec.name, video_dir=config.video_dir,
          level=config.level, grayscale=config.grayscale, split=config.split, seed=config.seed,
          **dict(config.distractor_options))

  # ---- static properties -------------------------------------------------------------------
  @property
  def task(self) -> str:
    return self._task.spec.name

  @property
  def config(self) -> EnvConfig:
    return self._config

  @property
  def mj_model(self) -> mujoco.MjModel:
    return self._task.mj_model

  @property
  def mjx_model(self) -> mjx.Model:
    return self._task.mjx_model

  @property
  def camera(self) -> int:
    return self._task.spec.camera

  @property
  def renderer(self):
    return self._renderer

  @property
  def distractor(self):
    return self._distractor

  def constants(self) -> dict:
    """The env's large static arrays (the distractor videos), for `with_constants`."""
    return {} if self._distractor is None else {"videos": self._distractor.videos}

  def with_constants(self, constants: dict) -> "PixelEnv":
    """A shallow copy using `constants` (as from `constants()`, possibly traced). A jitted program
    that takes them as an argument keeps them out of its executable: a 55 MB video set costs
    ~3.4 s of CPU compile per program as a constant (docs/PERF_NOTES.md, sixteenth session)."""
    if set(constants) != set(self.constants()):
      raise ValueError(f"constants {sorted(constants)} do not match this env's {sorted(self.constants())}")
    out = copy.copy(self)
    if self._distractor is not None:
      out._distractor = self._distractor.with_videos(constants["videos"])
    return out

  @property
  def action_size(self) -> int:
    return int(self._task.mj_model.nu)

  @property
  def observation_size(self) -> tuple[int, int, int]:
    return (self._config.image_size, self._config.image_size, 3)

  @property
  def episode_length(self) -> int:
    """Agent steps per episode: 1000 control steps / action_repeat."""
    return tasks.EPISODE_CONTROL_STEPS // self._config.action_repeat

  @property
  def control_steps_per_agent_step(self) -> int:
    return self._config.action_repeat

  @property
  def substeps_per_agent_step(self) -> int:
    return self._config.action_repeat * self._task.n_substeps

  # ---- pure functions ----------------------------------------------------------------------
  def _prepare(self, rng: jax.Array) -> tuple[initial_states.Init, mjx.Data]:
    """A fresh initial state and its kinematics (cheetah: after its 200 settling substeps)."""
    init = self._task.sample_init(rng)
    data = physics.step1(self.mjx_model, initial_states.data_from_init(self.mjx_model, self._template, init))
    if self._task.spec.settle_steps:
      data = tasks.settle(self._task, data)
      init = initial_states.Init(qpos=data.qpos, qvel=data.qvel, mocap_pos=data.mocap_pos, act=data.act)
    return init, data

  def _observe(self, data: mjx.Data, dstate) -> jax.Array:
    frame = self._renderer.render(data)
    if self._distractor is None:
      return frame["rgb"]
    return self._distractor.composite(dstate, frame["rgb"], frame["segmentation"], self._renderer.floor_geom_ids)

  def reset(self, rng: jax.Array, level=None, split=None) -> State:
    """Start an episode: random initial state, random distractor video/frame; one render.

    `level` (optional, may be traced) overrides the distractor level for this env. `split`
    (optional, may be traced; 0 train, 1 test) picks this env's videos when the env was made with
    `split="train+test"`; its auto-resets keep it. Without a distractor it changes nothing.
    """
    k_init, k_spare, k_dist, k_next = jax.random.split(rng, 4)
    if self._task.spec.settle_steps:
      # cheetah: the episode's state and the auto-reset spare settle (200 substeps each) in one
      # vmapped pass, so that physics is traced and compiled once (its env test: -9% on CPU).
      inits, datas = jax.vmap(self._prepare)(jnp.stack([k_init, k_spare]))
      data = jax.tree.map(lambda x: x[0], datas)
      spare = jax.tree.map(lambda x: x[1], inits)
    else:
      _, data = self._prepare(k_init)
      spare = self._prepare(k_spare)[0] if self._task.propose is not None else None
    info = {"rng": k_next, "agent_steps": jnp.zeros((), jnp.int32), "first": jnp.ones((), bool),
            "qpos": data.qpos, "qvel": data.qvel}
    if spare is not None:
      info["spare_init"] = spare
    if self._task.propose is not None:
      info["spare_ok"] = jnp.ones((), bool)
    dstate = None
    if self._distractor is not None:
      dstate = self._distractor.init(k_dist, level=level, split=split)
      info["distractor"] = dstate
    _, metrics = self._task.reward(data, jnp.zeros(self.action_size))
    metrics = jax.tree.map(jnp.zeros_like, metrics)
    return State(data=data, obs=self._observe(data, dstate), reward=jnp.zeros(()), done=jnp.zeros(()),
                 metrics=metrics, info=info)

  def step(self, state: State, action: jax.Array) -> State:
    """One agent step (action_repeat control steps, one frame), or a new episode after done=1."""
    state = self.physics_step(state, action)
    return state.replace(obs=self._observe(state.data, state.info.get("distractor")))

  def physics_step(self, state: State, action: jax.Array) -> State:
    """`step` without the observation (`obs` is carried over unchanged): for state-based use
    and for benchmarking the physics alone. The distractor playback still advances."""
    A = self.action_size
    assert action.shape == (A,), (action.shape, (A,))
    m, n = self.mjx_model, self._task.n_substeps
    total = self._config.action_repeat * n
    new_episode = state.done > 0
    rng, k_init, k_dist, k_adv = jax.random.split(state.info["rng"], 4)

    # Auto-reset: the next episode's initial state is swapped into the state fields (not the
    # derived ones, which step1/step2 recompute) just before the last kinematics pass.
    spare, spare_info = self._next_initial_state(state.info, k_init, new_episode)

    def control_step(carry, j):
      """n physics substeps, then the reward on the kinematics after them (dm_control's)."""
      d, r = carry

      def substep(d, i):
        d = physics.step2(m, d)
        d = _swap_in(d, spare, self._template.mocap_quat, new_episode & (j * n + i == total - 1))
        return physics.step1(m, d), None

      d, _ = jax.lax.scan(substep, d, jnp.arange(n))
      r_ctrl, metrics = self._task.reward(d, action)
      return (d, r + r_ctrl), metrics

    data = state.data.replace(ctrl=action.astype(state.data.ctrl.dtype))
    (data, reward), metrics = jax.lax.scan(control_step, (data, jnp.zeros(())),
                                           jnp.arange(self._config.action_repeat))
    metrics = jax.tree.map(lambda x: x[-1], metrics)

    unstable = ~(jnp.isfinite(data.qpos).all() & jnp.isfinite(data.qvel).all() & jnp.isfinite(reward))
    steps = jnp.where(new_episode, 0, state.info["agent_steps"] + 1)
    over = (steps >= self.episode_length) if self._config.time_limit else jnp.zeros((), bool)
    done = jnp.where(new_episode, False, unstable | over)
    reward = jnp.where(new_episode | unstable, 0.0, reward)
    metrics = jax.tree.map(lambda x: jnp.where(new_episode, jnp.zeros_like(x), x), metrics)

    info = dict(state.info, rng=rng, agent_steps=steps, first=new_episode, qpos=data.qpos, qvel=data.qvel, **spare_info)
    if self._distractor is not None:
      old = state.info["distractor"]
      dstate = jax.tree.map(lambda a, b: jnp.where(new_episode, a, b),
                            self._distractor.init(k_dist, level=old.level, split=self._distractor.split_of(old)),
                            self._distractor.advance(old, k_adv))
      info["distractor"] = dstate
    return State(data=data, obs=state.obs, reward=reward.astype(jnp.float32),
                 done=done.astype(jnp.float32), metrics=metrics, info=info)

  def _next_initial_state(self, info, rng, new_episode):
    """(initial state auto-reset would start from now, updated spare-state info entries).

    Most tasks: a fresh draw (random numbers only). cheetah: the settled spare from `reset`.
    finger, ball_in_cup (rejection-sampled): a spare kept in `info`, refilled with one
    candidate + collision check per step (instead of 16 at once) after it has been used.
    """
    task = self._task
    if task.spec.settle_steps:
      return info["spare_init"], {}
    if task.propose is None:
      return task.sample_init(rng), {}
    spare, ok = info["spare_init"], info["spare_ok"]
    candidate = task.propose(rng)
    accepted = task.accept(candidate)
    take = new_episode | (~ok & accepted)
    new_spare = jax.tree.map(lambda c, s: jnp.where(take, c, s), candidate, spare)
    new_ok = jnp.where(new_episode, accepted, ok | accepted)
    return spare, {"spare_init": new_spare, "spare_ok": new_ok}

  def render(self, state: State) -> dict[str, jax.Array]:
    """{"rgb": uint8[H,W,3], "segmentation": int32[H,W]} of `state`, without distractors."""
    return self._renderer.render(state.data)


def _swap_in(d: mjx.Data, init: initial_states.Init, mocap_quat0: jax.Array, where: jax.Array) -> mjx.Data:
  """`d` with its state fields (qpos, qvel, act, mocap, time, warm start) from `init` where `where`.

  Everything else in `mjx.Data` is derived from these by `step1` / `step2`, so this is a complete
  reset of the simulator at the cost of a select over a few hundred floats.
  """
  sel = lambda new, old: jnp.where(where, new.astype(old.dtype).reshape(old.shape), old)
  return d.replace(qpos=sel(init.qpos, d.qpos), qvel=sel(init.qvel, d.qvel), act=sel(init.act, d.act),
                   mocap_pos=sel(init.mocap_pos, d.mocap_pos),
                   mocap_quat=sel(mocap_quat0, d.mocap_quat),
                   time=sel(jnp.zeros(()), d.time), qacc_warmstart=sel(jnp.zeros_like(d.qacc_warmstart), d.qacc_warmstart))
