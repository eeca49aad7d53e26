"""The paper's tasks: registry of specs and host-side builders of their physics.

A `TaskSpec` names a DeepMind Control Suite task the way the field does (`walker-walk`) and fixes
what Dreamer (and so the paper) used: dm_control's control timestep, 1000 control steps per
episode, camera 0 (camera 2 for quadruped). `build(spec)` returns a `TaskPhysics`: the MuJoCo model,
its MJX copy, the number of physics substeps per control step, the initial-state sampler and the
reward `(data, action) -> (reward, metrics)` evaluated on `physics.step1`-ed data.

Physics comes from MuJoCo Playground's DMC ports (`impl="jax"`), which keep dm_control's
geometry but lower solver iterations (and change cartpole's integrator to Euler and finger's to
implicitfast): we keep those. Timesteps are set back to dm_control's where Playground differs:
reacher simulates at 0.02 s (Playground 0.005) and finger at 0.01 s (Playground 0.005).
Quadruped is our port (quadruped.py).

Initial states follow dm_control rather than Playground where the two differ: ball_in_cup draws a
random, non-penetrating ball position (Playground: fixed), finger rejects penetrating joint angles.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import mujoco
from mujoco import mjx
from mujoco_playground._src import dm_control_suite
from mujoco_playground._src.dm_control_suite import reacher as pg_reacher

from mjx_infopower.envs import initial_states
from mjx_infopower.envs import physics
from mjx_infopower.envs import quadruped

EPISODE_CONTROL_STEPS = 1000  # dm_control time_limit / control_timestep for every task here

RewardFn = Callable[[mjx.Data, jax.Array], "tuple[jax.Array, dict[str, jax.Array]]"]


@dataclasses.dataclass(frozen=True)
class TaskSpec:
  """Static description of one task (what Dreamer ran)."""
  name: str              # "walker-walk"
  playground: str | None  # Playground env name, None for our own ports
  ctrl_dt: float         # dm_control control timestep (s)
  sim_dt: float          # dm_control physics timestep (s)
  camera: int            # camera id rendered
  settle_steps: int = 0  # zero-action substeps after sampling (cheetah: 200, as dm_control)


@dataclasses.dataclass(frozen=True)
class TaskPhysics:
  """Host-side, static physics of a task."""
  spec: TaskSpec
  mj_model: mujoco.MjModel
  mjx_model: mjx.Model
  n_substeps: int
  sample_init: initial_states.Sampler  # a complete draw from the initial-state distribution
  reward: RewardFn
  # For rejection-sampled distributions: one candidate and its acceptance test, so auto-reset
  # can refill a spare initial state one candidate per step instead of N_CANDIDATES at once.
  propose: initial_states.Sampler | None = None
  accept: Callable[[initial_states.Init], jax.Array] | None = None


_SPECS = [
    # name, playground, ctrl_dt, sim_dt, camera, settle
    TaskSpec("walker-walk", "WalkerWalk", 0.025, 0.0025, 0),
    TaskSpec("walker-stand", "WalkerStand", 0.025, 0.0025, 0),
    TaskSpec("walker-run", "WalkerRun", 0.025, 0.0025, 0),
    TaskSpec("cheetah-run", "CheetahRun", 0.01, 0.01, 0, settle_steps=200),
    TaskSpec("finger-spin", "FingerSpin", 0.02, 0.01, 0),
    TaskSpec("hopper-stand", "HopperStand", 0.02, 0.005, 0),
    TaskSpec("hopper-hop", "HopperHop", 0.02, 0.005, 0),
    TaskSpec("ball_in_cup-catch", "BallInCup", 0.02, 0.002, 0),
    TaskSpec("cartpole-balance_sparse", "CartpoleBalanceSparse", 0.01, 0.01, 0),
    TaskSpec("cartpole-balance", "CartpoleBalance", 0.01, 0.01, 0),
    TaskSpec("cartpole-swingup", "CartpoleSwingup", 0.01, 0.01, 0),
    TaskSpec("reacher-easy", "ReacherEasy", 0.02, 0.02, 0),
    TaskSpec("quadruped-walk", None, quadruped.CONTROL_TIMESTEP, 0.005, 2),
    TaskSpec("quadruped-run", None, quadruped.CONTROL_TIMESTEP, 0.005, 2),
]
TASKS: dict[str, TaskSpec] = {s.name: s for s in _SPECS}


def get_spec(name: str) -> TaskSpec:
  """The spec of `name`, or an error listing the known tasks."""
  if name not in TASKS:
    raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(sorted(TASKS))}")
  return TASKS[name]


def _n_substeps(spec: TaskSpec) -> int:
  n = round(spec.ctrl_dt / spec.sim_dt)
  if abs(n * spec.sim_dt - spec.ctrl_dt) > 1e-9:
    raise ValueError(f"{spec.name}: ctrl_dt {spec.ctrl_dt} is not a multiple of sim_dt {spec.sim_dt}")
  return n


def _playground_reward(pg_env: Any) -> RewardFn:
  """Playground's own reward function, called on fresh (step1-ed) kinematics."""

  def reward(data, action):
    metrics: dict[str, jax.Array] = {}
    r = pg_env._get_reward(data, action, {}, metrics)  # pylint: disable=protected-access
    return r, metrics

  return reward


def _samplers(spec: TaskSpec, mj_model: mujoco.MjModel, mjx_model: mjx.Model):
  """(sample_init, propose, accept) of the task's initial-state distribution."""
  domain = spec.name.split("-")[0]
  if domain in ("walker", "hopper", "cheetah"):
    return initial_states.joints_sampler(mj_model), None, None
  if domain in ("finger", "ball_in_cup"):
    propose = (initial_states.joints_sampler(mj_model) if domain == "finger"
               else initial_states.ball_in_cup_candidate(mj_model))
    accept = initial_states.non_penetrating(mjx_model, mjx.make_data(mjx_model))
    return initial_states.first_accepted(propose, accept), propose, accept
  if domain == "cartpole":
    return initial_states.cartpole_sampler(mj_model, swing_up=spec.name.endswith("swingup")), None, None
  if domain == "reacher":
    return initial_states.reacher_sampler(mj_model), None, None
  if domain == "quadruped":
    return quadruped.sampler(mj_model), None, None
  raise NotImplementedError(f"no initial-state sampler for {spec.name}")


def _reacher_model(xml_path, target_size: float, assets) -> mujoco.MjModel:
  """Playground 0.2.0's `reacher._make_model`, fixed: it compares version strings, so on
  mujoco 3.17 ("3.17.0" < "3.3.0") it calls the removed `MjSpec.find_body`."""
  spec = mujoco.MjSpec.from_string(xml_path.read_text(), assets)
  spec.body("target").first_geom().size[0] = target_size
  return spec.compile()


def build(spec: TaskSpec, contacts: str = "pruned") -> TaskPhysics:
  """Load the model (host side, slow: seconds) and assemble the task's pure functions.

  contacts: quadruped's contact set, "pruned" or "full" (quadruped.make_mj_model); ignored by
  the Playground tasks."""
  if spec.playground == "ReacherEasy":
    pg_reacher._make_model = _reacher_model  # pylint: disable=protected-access
  if spec.playground is not None:
    pg_env = dm_control_suite.load(
        spec.playground, config_overrides={"impl": "jax", "ctrl_dt": spec.ctrl_dt, "sim_dt": spec.sim_dt})
    mj_model, mjx_model = pg_env.mj_model, pg_env.mjx_model
    reward = _playground_reward(pg_env)
  else:
    speed = quadruped.WALK_SPEED if spec.name == "quadruped-walk" else quadruped.RUN_SPEED
    mj_model = quadruped.make_mj_model(speed, contacts)
    mjx_model = mjx.put_model(mj_model, impl="jax")
    reward = quadruped.reward_fn(mj_model, speed)
  if abs(mj_model.opt.timestep - spec.sim_dt) > 1e-12:
    raise AssertionError(f"{spec.name}: model timestep {mj_model.opt.timestep} != {spec.sim_dt}")
  if spec.camera >= mj_model.ncam:
    raise ValueError(f"{spec.name}: camera {spec.camera} but the model has {mj_model.ncam} cameras")
  sample_init, propose, accept = _samplers(spec, mj_model, mjx_model)
  return TaskPhysics(spec=spec, mj_model=mj_model, mjx_model=mjx_model, n_substeps=_n_substeps(spec),
                     sample_init=sample_init, reward=reward, propose=propose, accept=accept)


def settle(task: TaskPhysics, data: mjx.Data) -> mjx.Data:
  """dm_control cheetah's `for _ in range(200): physics.step()` with zero controls, time reset."""
  if task.spec.settle_steps == 0:
    return data
  data = physics.substeps(task.mjx_model, data.replace(ctrl=data.ctrl * 0), task.spec.settle_steps)
  return data.replace(time=data.time * 0)
