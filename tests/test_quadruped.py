"""Quadruped contact pruning (envs/quadruped.py): the pruned model is dm_control's minus geom pairs
that cannot touch, and MJX steps it like the full one.

The kinematic test samples the same widened joint set the exclusion list was derived from
(scripts/quadruped_contacts.py minimises over it; here a cheap random check) and also asserts that
some kept self-collision pair does touch there, so the sampler is not vacuous.
"""

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from mujoco.mjx._src import collision_driver

from mjx_infopower.envs import initial_states
from mjx_infopower.envs import physics
from mjx_infopower.envs import quadruped
from tests import script_module, test_envs


@functools.lru_cache(maxsize=None)
def _model(contacts: str) -> mujoco.MjModel:
  return quadruped.make_mj_model(quadruped.WALK_SPEED, contacts)


def _pairs(m):
  return {(int(a), int(b)) for a, b, _ in collision_driver.geom_pairs(m)}


def test_constants_are_dm_controls():
  from dm_control.suite import quadruped as dmc_quadruped
  # pylint: disable=protected-access
  assert (quadruped.WALK_SPEED, quadruped.RUN_SPEED, quadruped.TIME_LIMIT, quadruped.CONTROL_TIMESTEP) == (
      dmc_quadruped._WALK_SPEED, dmc_quadruped._RUN_SPEED, dmc_quadruped._DEFAULT_TIME_LIMIT,
      dmc_quadruped._CONTROL_TIMESTEP)


def test_pruned_model_is_full_model_minus_excluded_self_pairs():
  full, pruned = _model("full"), _model("pruned")
  assert quadruped.n_geom_pairs(full) == 159 and quadruped.n_geom_pairs(pruned) < quadruped.n_geom_pairs(full)
  assert _pairs(pruned) < _pairs(full)
  floor = full.geom("floor").id
  dropped = _pairs(full) - _pairs(pruned)
  assert all(floor not in p for p in dropped), "a floor pair was dropped"
  dropped_bodies = {tuple(sorted((full.body(full.geom_bodyid[a]).name, full.body(full.geom_bodyid[b]).name)))
                    for a, b in dropped}
  assert dropped_bodies == {tuple(sorted(p)) for p in quadruped.EXCLUDED_BODY_PAIRS}
  # Everything but the exclude list (and the name buffer that holds its empty names) is identical.
  for name in dir(full):
    a = getattr(full, name)
    if isinstance(a, np.ndarray) and not name.startswith(("_", "exclude", "name")):
      np.testing.assert_array_equal(a, getattr(pruned, name), err_msg=name)
  assert full.nexclude == 0 and pruned.nexclude == len(quadruped.EXCLUDED_BODY_PAIRS)
  with pytest.raises(ValueError, match="contacts must be one of"):
    quadruped.make_mj_model(quadruped.WALK_SPEED, "none")


def test_excluded_pairs_cannot_touch_over_widened_joint_ranges():
  """Minimum distance of every excluded geom pair over the widened joint set the exclusions were
  derived on (hinges PRUNE_JOINT_MARGIN_DEG past their ranges, leg couplings violated by up to
  PRUNE_COUPLING_DEG) is > 0; a kept pair (shin vs torso) does touch there, so the search finds
  contacts where there are any."""
  full, pruned = _model("full"), _model("pruned")
  dropped = sorted(_pairs(full) - _pairs(pruned))
  kept = (full.geom("shin_front_left").id, full.geom("torso").id)
  assert kept in _pairs(pruned) or kept[::-1] in _pairs(pruned)
  contacts = script_module.load("quadruped_contacts")   # the script's kinematic minimiser
  dist = contacts.kinematic(full, quadruped.PRUNE_JOINT_MARGIN_DEG, samples=300,
                            coupling_deg=quadruped.PRUNE_COUPLING_DEG, pairs=dropped + [kept])
  kept_name = f"{full.geom(kept[0]).name}|{full.geom(kept[1]).name}"
  assert dist.pop(kept_name) < 0, "the search missed a known contact"
  closest = min(dist, key=dist.get)
  assert dist[closest] > 0, f"excluded pair {closest} can touch: distance {dist[closest]:.4f}"


def test_full_model_never_contacts_an_excluded_pair_and_c_steps_match():
  """MuJoCo's C engine on dm_control's initial-state rule (random orientation, raised in 1 cm
  steps until nothing touches), falls, landings and random controls: 8 episodes x 600 substeps.
  In the full model no contact joins an excluded body pair, so a pruned step from each state
  equals the full one exactly (the same contacts, in the same order). The MJX form of the step
  check is the slow test below."""
  full, pruned = _model("full"), _model("pruned")
  df, dp = mujoco.MjData(full), mujoco.MjData(pruned)
  excluded = {frozenset((full.body(a).id, full.body(b).id)) for a, b in quadruped.EXCLUDED_BODY_PAIRS}
  root = int(full.jnt_qposadr[full.joint("root").id])
  lo, hi = full.actuator_ctrlrange.T
  rng = np.random.default_rng(0)
  floor_contacts = 0
  floor = full.geom("floor").id
  hinges = np.flatnonzero(full.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)
  qmin, qmax = np.full(len(hinges), np.inf), np.full(len(hinges), -np.inf)
  for _ in range(8):
    mujoco.mj_resetData(full, df)
    quat = rng.normal(size=4)
    df.qpos[root + 3:root + 7] = quat / np.linalg.norm(quat)
    for z in np.arange(0.0, 2.0, quadruped.HEIGHT_STEP):
      df.qpos[root + 2] = z
      mujoco.mj_forward(full, df)
      if df.ncon == 0:
        break
    for t in range(600):
      if t % 8 == 0:
        ctrl = rng.uniform(lo, hi)
      df.ctrl[:] = ctrl
      for name in ("qpos", "qvel", "act", "ctrl", "qacc_warmstart"):
        getattr(dp, name)[:] = getattr(df, name)
      dp.time = df.time
      mujoco.mj_step(full, df)
      mujoco.mj_step(pruned, dp)
      for c in df.contact[:df.ncon]:
        bodies = frozenset((int(full.geom_bodyid[c.geom1]), int(full.geom_bodyid[c.geom2])))
        assert bodies not in excluded, f"excluded bodies {sorted(full.body(b).name for b in bodies)} touch"
        floor_contacts += floor in (c.geom1, c.geom2)
      q = df.qpos[full.jnt_qposadr[hinges]]
      qmin, qmax = np.minimum(qmin, q), np.maximum(qmax, q)
      np.testing.assert_array_equal(df.qpos, dp.qpos)
      np.testing.assert_array_equal(df.qvel, dp.qvel)
  # Not vacuous: it falls and lands, and every hinge sweeps over 40% of its range (kept
  # self-contacts are rare in rollouts: none in 16,000 such substeps).
  assert floor_contacts > 1000, floor_contacts
  lo_r, hi_r = full.jnt_range[hinges].T
  coverage = (qmax - qmin) / (hi_r - lo_r)
  assert coverage.min() > 0.4, np.round(coverage, 2)


@pytest.mark.slow
def test_full_and_pruned_mjx_steps_match():
  """From each state of a full-model trajectory (dm_control's initial states, falls, landings and
  random controls: B envs x N substeps), one MJX substep of the pruned model gives the full one's
  next state to round-off. Compared step by step, since whole trajectories of this chaotic system
  drift apart from round-off alone (scripts/quadruped_contacts.py parity --chaos-eps)."""
  B, N = 4, 120
  keys = jax.random.split(jax.random.PRNGKey(3), B)
  ctrl = jnp.repeat(jax.random.uniform(jax.random.PRNGKey(4), (N // 8, B, 12), minval=-1, maxval=1), 8, axis=0)
  full, pruned = (mjx.put_model(_model(c), impl="jax") for c in ("full", "pruned"))
  t_full, t_pruned = mjx.make_data(full), mjx.make_data(pruned)
  sample = quadruped.sampler(_model("full"))

  def one(key, ctrl):
    d = physics.step1(full, initial_states.data_from_init(full, t_full, sample(key)))
    def body(d, c):
      d = d.replace(ctrl=c)
      p = t_pruned.replace(qpos=d.qpos, qvel=d.qvel, act=d.act, ctrl=d.ctrl, time=d.time,
                           qacc_warmstart=d.qacc_warmstart)
      p = physics.substep(pruned, physics.step1(pruned, p))
      d = physics.substep(full, d)
      return d, (d.qpos, p.qpos, d.qvel, p.qvel)
    return jax.lax.scan(body, d, ctrl)[1]

  run = lambda keys, ctrl: jax.vmap(one, in_axes=(0, 1), out_axes=1)(keys, ctrl)
  q_full, q_pruned, v_full, v_pruned = map(np.asarray, test_envs.compiled(run, keys, ctrl)(keys, ctrl))
  assert np.isfinite(q_full).all()
  assert np.ptp(q_full[:, :, 7:], axis=0).max() > 0.05, "the legs did not move"
  assert np.abs(q_full - q_pruned).max() <= 1e-5, np.abs(q_full - q_pruned).max()
  assert np.abs(v_full - v_pruned).max() <= 1e-3 * max(1.0, np.abs(v_full).max()), np.abs(v_full - v_pruned).max()


def test_env_contacts_override_selects_the_model():
  """envs.make(..., contacts=) reaches quadruped's model; a bad value names the problem."""
  from mjx_infopower import envs
  full = envs.make("quadruped-walk", contacts="full")
  pruned = envs.make("quadruped-walk")
  assert quadruped.n_geom_pairs(full.mj_model) == quadruped.n_geom_pairs(_model("full"))
  assert quadruped.n_geom_pairs(pruned.mj_model) == quadruped.n_geom_pairs(_model("pruned"))
  assert quadruped.n_geom_pairs(pruned.mj_model) < quadruped.n_geom_pairs(full.mj_model)
  with pytest.raises(ValueError, match="contacts"):
    envs.make("quadruped-walk", contacts="some")
