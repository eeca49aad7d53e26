"""Jittable initial-state distributions of the DeepMind Control Suite tasks.

Each sampler maps `rng -> Init` (raw qpos/qvel/mocap, no physics yet); the env turns an `Init` into
an `mjx.Data` with `physics.step1`. Sampling is a handful of random numbers (plus, where dm_control
rejects penetrating states, a few kinematics+collision passes), so auto-reset can draw a fresh
initial state on every step for almost nothing.

The distributions are dm_control's (`dm_control/suite/*.py: initialize_episode`); rejection loops
(`while penetrating: resample`) become a fixed number of candidates of which the first
non-penetrating one is taken (the chance that all fail is below 1e-9 for these tasks).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from mjx_infopower.envs import physics

N_CANDIDATES = 16  # candidates per rejection-sampled initial state (static)


@struct.dataclass
class Init:
  """Raw simulator state at the start of an episode (before kinematics)."""
  qpos: jax.Array        # [nq]
  qvel: jax.Array        # [nv]
  mocap_pos: jax.Array   # [nmocap, 3]
  act: jax.Array         # [na]


Sampler = Callable[[jax.Array], Init]


def mocap_pos0(mj_model: mujoco.MjModel) -> np.ndarray:
  """[nmocap, 3] reference positions of the mocap bodies (as mj_resetData sets them)."""
  pos = np.zeros((mj_model.nmocap, 3), np.float32)
  for b in np.nonzero(mj_model.body_mocapid >= 0)[0]:
    pos[mj_model.body_mocapid[b]] = mj_model.body_pos[b]
  return pos


def default_init(mj_model: mujoco.MjModel, qpos=None, qvel=None, mocap_pos=None) -> Init:
  """The model's reference state with the given fields replaced."""
  return Init(
      qpos=jnp.asarray(mj_model.qpos0, jnp.float32) if qpos is None else qpos,
      qvel=jnp.zeros(mj_model.nv, jnp.float32) if qvel is None else qvel,
      mocap_pos=jnp.asarray(mocap_pos0(mj_model)) if mocap_pos is None else mocap_pos,
      act=jnp.zeros(mj_model.na, jnp.float32))


def data_from_init(mjx_model: mjx.Model, template: mjx.Data, init: Init) -> mjx.Data:
  """`template` (an `mjx.make_data`) with the initial state written in; kinematics not yet run."""
  return template.replace(qpos=init.qpos, qvel=init.qvel, act=init.act,
                          mocap_pos=init.mocap_pos.reshape(template.mocap_pos.shape))


def randomize_limited_and_rotational_joints(mj_model: mujoco.MjModel) -> Callable[[jax.Array, jax.Array], jax.Array]:
  """dm_control's `randomizers.randomize_limited_and_rotational_joints` as `(rng, qpos) -> qpos`.

  Limited hinges/slides ~ U(range); unlimited hinges ~ U(-pi, pi); free joints get a quaternion
  from U[0,1)^4 normalised (dm_control's own quirk, kept); unlimited ball joints a uniform unit
  quaternion. Limited ball joints are not used by these tasks and raise.
  """
  lows, highs, adrs, quat_adrs, ball_adrs = [], [], [], [], []
  for j in range(mj_model.njnt):
    jtype, adr = int(mj_model.jnt_type[j]), int(mj_model.jnt_qposadr[j])
    limited = bool(mj_model.jnt_limited[j])
    lo, hi = (float(x) for x in mj_model.jnt_range[j])
    if jtype in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
      if limited:
        adrs.append(adr); lows.append(lo); highs.append(hi)
      elif jtype == int(mujoco.mjtJoint.mjJNT_HINGE):
        adrs.append(adr); lows.append(-np.pi); highs.append(np.pi)
    elif jtype == int(mujoco.mjtJoint.mjJNT_BALL):
      if limited:
        raise NotImplementedError(f"limited ball joint {mj_model.joint(j).name!r} is not supported")
      ball_adrs.append(adr)
    elif jtype == int(mujoco.mjtJoint.mjJNT_FREE):
      quat_adrs.append(adr + 3)
  adrs_a = np.asarray(adrs, np.int32)
  lows_a, highs_a = np.asarray(lows, np.float32), np.asarray(highs, np.float32)

  def sample(rng: jax.Array, qpos: jax.Array) -> jax.Array:
    k_scalar, k_free, k_ball = jax.random.split(rng, 3)
    if adrs:
      qpos = qpos.at[adrs_a].set(jax.random.uniform(k_scalar, (len(adrs),), minval=lows_a, maxval=highs_a))
    for i, adr in enumerate(quat_adrs):
      q = jax.random.uniform(jax.random.fold_in(k_free, i), (4,))
      qpos = qpos.at[adr:adr + 4].set(q / jnp.linalg.norm(q))
    for i, adr in enumerate(ball_adrs):
      q = jax.random.normal(jax.random.fold_in(k_ball, i), (4,))
      qpos = qpos.at[adr:adr + 4].set(q / jnp.linalg.norm(q))
    return qpos

  return sample


def non_penetrating(mjx_model: mjx.Model, template: mjx.Data) -> Callable[[Init], jax.Array]:
  """`init -> bool`: no geom pair penetrates (one kinematics + collision pass, no dynamics)."""
  return lambda init: ~physics.is_penetrating(mjx_model, data_from_init(mjx_model, template, init))


def first_accepted(candidate: Sampler, accept: Callable[[Init], jax.Array], n: int = N_CANDIDATES) -> Sampler:
  """Rejection sampling made jittable: draw `n` candidates, keep the first accepted one.

  Cost: `n` candidates and checks. If none is accepted (probability < 1e-9 here) the last is used.
  """

  def sample(rng: jax.Array) -> Init:
    inits = jax.vmap(candidate)(jax.random.split(rng, n))
    ok = jax.vmap(accept)(inits)
    idx = jnp.where(jnp.any(ok), jnp.argmax(ok), n - 1)
    return jax.tree.map(lambda x: x[idx], inits)

  return sample


def joints_sampler(mj_model: mujoco.MjModel) -> Sampler:
  """walker, hopper, cheetah (before settling): `randomize_limited_and_rotational_joints`."""
  randomize = randomize_limited_and_rotational_joints(mj_model)
  return lambda rng: default_init(mj_model, qpos=randomize(rng, jnp.asarray(mj_model.qpos0, jnp.float32)))


def reacher_sampler(mj_model: mujoco.MjModel) -> Sampler:
  """reacher: random joints; target at angle U(0, 2pi), radius U(.05, .2) (dm_control reacher.py)."""
  randomize = randomize_limited_and_rotational_joints(mj_model)
  target_mocap = int(mj_model.body("target").mocapid[0])
  base = jnp.asarray(mocap_pos0(mj_model))

  def sample(rng):
    k_joint, k_angle, k_radius = jax.random.split(rng, 3)
    qpos = randomize(k_joint, jnp.asarray(mj_model.qpos0, jnp.float32))
    angle = jax.random.uniform(k_angle, ()) * 2 * jnp.pi
    radius = jax.random.uniform(k_radius, (), minval=0.05, maxval=0.2)
    mocap = base.at[target_mocap, :2].set(radius * jnp.array([jnp.sin(angle), jnp.cos(angle)]))
    return default_init(mj_model, qpos=qpos, mocap_pos=mocap)

  return sample


def cartpole_sampler(mj_model: mujoco.MjModel, swing_up: bool) -> Sampler:
  """cartpole (dm_control cartpole.py `Balance.initialize_episode`), one pole."""
  nq, nv = mj_model.nq, mj_model.nv

  def sample(rng):
    k1, k2, k3, k_vel = jax.random.split(rng, 4)
    qpos = jnp.zeros(nq, jnp.float32)
    if swing_up:
      qpos = qpos.at[0].set(0.01 * jax.random.normal(k1))
      qpos = qpos.at[1].set(jnp.pi + 0.01 * jax.random.normal(k2))
      qpos = qpos.at[2:].set(0.1 * jax.random.normal(k3, (nq - 2,)))
    else:
      qpos = qpos.at[0].set(jax.random.uniform(k1, (), minval=-0.1, maxval=0.1))
      qpos = qpos.at[1:].set(jax.random.uniform(k2, (nq - 1,), minval=-0.034, maxval=0.034))
    qvel = 0.01 * jax.random.normal(k_vel, (nv,))
    return default_init(mj_model, qpos=qpos, qvel=qvel)

  return sample


def ball_in_cup_candidate(mj_model: mujoco.MjModel) -> Sampler:
  """ball_in_cup: ball_x ~ U(-.2, .2), ball_z ~ U(.2, .5), cup at rest (to be rejection-sampled)."""
  ax = int(mj_model.jnt_qposadr[mj_model.joint("ball_x").id])
  az = int(mj_model.jnt_qposadr[mj_model.joint("ball_z").id])

  def sample(rng):
    kx, kz = jax.random.split(rng)
    qpos = jnp.asarray(mj_model.qpos0, jnp.float32)
    qpos = qpos.at[ax].set(jax.random.uniform(kx, (), minval=-0.2, maxval=0.2))
    qpos = qpos.at[az].set(jax.random.uniform(kz, (), minval=0.2, maxval=0.5))
    return default_init(mj_model, qpos=qpos)

  return sample
