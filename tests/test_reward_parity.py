"""Reward parity with dm_control (the reference), >= 50 random states per task, within 1e-3.

The states are the ones the env visits (tests/test_envs.py `rollout`: B random initial states x T
random-action steps, action_repeat=1, so each reward is one control step's; for tasks sharing a
model with a sibling, e.g. walker-run, the sibling's states with the task's reward function). For each we set the
same qpos, qvel, ctrl (act, target) in dm_control's physics, call `physics.forward()` and the
task's `get_reward`, and compare with the env's reward. This also checks that the env evaluates
rewards on the kinematics after the step (Playground's stale ones are up to 5e-3 off).
"""

import functools

import jax
import numpy as np
import pytest
from dm_control import suite

from mjx_infopower import envs
from tests import test_envs

TOL = 1e-3


@functools.lru_cache(maxsize=None)
def _dm_env(task: str):
  domain, name = task.split("-")
  return suite.load(domain, name, task_kwargs={"random": 0})


def dm_rewards(task: str, qpos, qvel, ctrl, act, mocap_pos):
  """dm_control's reward for each state (rows of qpos, qvel, ctrl, act, mocap_pos)."""
  env = _dm_env(task)
  physics, dm_task = env.physics, env.task
  out = []
  for i in range(len(qpos)):
    with physics.reset_context():
      physics.data.qpos[:] = qpos[i]
      physics.data.qvel[:] = qvel[i]
      physics.data.ctrl[:] = ctrl[i]
      if physics.model.na:
        physics.data.act[:] = act[i]
      if task.startswith("reacher"):  # dm_control moves a geom; Playground a mocap body
        physics.named.model.geom_pos["target", ["x", "y"]] = mocap_pos[i, 0, :2]
    out.append(float(dm_task.get_reward(physics)))
  return np.asarray(out)


def _sibling_rewards(task: str, data, actions):
  """`task`'s reward on states its model-sharing sibling visited (vmapped, jitted reward only)."""
  reward = envs._physics(task, "pruned").reward  # pylint: disable=protected-access
  return np.asarray(jax.jit(jax.vmap(lambda d, a: reward(d, a)[0]))(data, actions))


@pytest.mark.parametrize("task", [pytest.param(t, marks=test_envs.on_rollouts_worker(test_envs.SIBLINGS.get(t, t)))
                                  for t in sorted(envs.TASKS)])
def test_reward_matches_dm_control(task):
  sibling = test_envs.SIBLINGS.get(task)
  r = test_envs.rollout(sibling or task)
  n = test_envs.T * test_envs.B
  flat = lambda x: np.asarray(x).reshape((n,) + np.asarray(x).shape[2:])
  d = jax.tree.map(flat, r.states.data)
  qpos, qvel, act, mocap = d.qpos, d.qvel, d.act, d.mocap_pos
  ctrl = flat(r.actions)
  ours = _sibling_rewards(task, d, ctrl) if sibling else flat(r.states.reward)
  assert len(ours) >= 50
  ref = dm_rewards(task, qpos, qvel, ctrl, act, mocap)
  err = np.abs(ours - ref)
  assert err.max() <= TOL, (f"{task}: max |reward - dm_control| = {err.max():.2e} at state {err.argmax()} "
                            f"(ours {ours[err.argmax()]:.6f}, dm_control {ref[err.argmax()]:.6f})")
