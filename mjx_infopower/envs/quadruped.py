"""Quadruped walk / run: dm_control's quadruped model and task, ported to MJX.

Playground has no quadruped port, so we build it from the installed dm_control package:
`dm_control.suite.quadruped.make_model(floor_size=time_limit * speed, terrain=False,
rangefinders=False, walls_and_ball=False)`, i.e. exactly the model `quadruped.walk()` and
`quadruped.run()` load. Reward (`Move.get_reward`): `_upright_reward(physics) * move_reward` with
`move_reward = tolerance(velocimeter_x, bounds=(speed, inf), margin=speed, value_at_margin=.5,
sigmoid="linear")`. Initial state (`Move.initialize_episode`): orientation = normalised N(0, I_4)
quaternion, joints at zero, and the root raised in 1 cm steps from z=0 until nothing touches
(`_find_non_contacting_height`). We compute that height analytically: with the joints at zero the
body is rigid, so the lowest point of every collision geom under an orientation is a closed-form
support function of that orientation (sphere, capsule, ellipsoid, cylinder), and the first 1 cm
step above it is a `ceil` -- no loop, no collision pass.

Solver settings: MJX runs the constraint solver for a fixed budget under `vmap`, so like
Playground's ports we lower dm_control's defaults (100 iterations / 50 line-search) to 4 / 8
(`SOLVER_ITERATIONS`); the model is otherwise unchanged.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from dm_control.suite import common as dmc_common
from dm_control.suite import quadruped as dmc_quadruped
from mujoco import mjx
from mujoco_playground._src import reward as pg_reward

from mjx_infopower.envs import initial_states

WALK_SPEED = dmc_quadruped._WALK_SPEED  # pylint: disable=protected-access
RUN_SPEED = dmc_quadruped._RUN_SPEED  # pylint: disable=protected-access
TIME_LIMIT = dmc_quadruped._DEFAULT_TIME_LIMIT  # pylint: disable=protected-access
CONTROL_TIMESTEP = dmc_quadruped._CONTROL_TIMESTEP  # pylint: disable=protected-access
SOLVER_ITERATIONS = (4, 8)  # (iterations, ls_iterations); dm_control: (100, 50)
HEIGHT_STEP = 0.01  # dm_control raises the body in 1 cm increments


def make_mj_model(speed: float) -> mujoco.MjModel:
  """The MuJoCo model dm_control's quadruped walk (speed .5) / run (speed 5) loads."""
  xml = dmc_quadruped.make_model(floor_size=TIME_LIMIT * speed, terrain=False,
                                 rangefinders=False, walls_and_ball=False)
  mj_model = mujoco.MjModel.from_xml_string(xml, dmc_common.ASSETS)
  mj_model.opt.iterations, mj_model.opt.ls_iterations = SOLVER_ITERATIONS
  return mj_model


def _rigid_geoms(mj_model: mujoco.MjModel):
  """Collision geoms (all but the floor) in the root frame with the joints at zero."""
  d = mujoco.MjData(mj_model)
  root_adr = mj_model.jnt_qposadr[mj_model.joint("root").id]
  d.qpos[:] = mj_model.qpos0
  d.qpos[root_adr:root_adr + 7] = [0, 0, 0, 1, 0, 0, 0]
  mujoco.mj_kinematics(mj_model, d)
  floor = mj_model.geom("floor").id
  ids = [g for g in range(mj_model.ngeom)
         if g != floor and (mj_model.geom_contype[g] or mj_model.geom_conaffinity[g])]
  supported = {int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_CAPSULE),
               int(mujoco.mjtGeom.mjGEOM_ELLIPSOID), int(mujoco.mjtGeom.mjGEOM_CYLINDER)}
  for g in ids:
    if int(mj_model.geom_type[g]) not in supported:
      raise NotImplementedError(f"geom {mj_model.geom(g).name!r} type {mj_model.geom_type[g]} has no support function")
  return (np.asarray(ids), d.geom_xpos[ids].astype(np.float32),
          d.geom_xmat[ids].reshape(-1, 3, 3).astype(np.float32),
          mj_model.geom_size[ids].astype(np.float32), mj_model.geom_type[ids].astype(int))


def lowest_point_fn(mj_model: mujoco.MjModel):
  """`quat -> z` of the lowest collision-geom point with the root at the origin, joints at zero."""
  _, pos, mat, size, gtype = _rigid_geoms(mj_model)
  is_sphere = jnp.asarray(gtype == int(mujoco.mjtGeom.mjGEOM_SPHERE))
  is_capsule = jnp.asarray(gtype == int(mujoco.mjtGeom.mjGEOM_CAPSULE))
  is_ellipsoid = jnp.asarray(gtype == int(mujoco.mjtGeom.mjGEOM_ELLIPSOID))
  pos, mat, size = jnp.asarray(pos), jnp.asarray(mat), jnp.asarray(size)

  def lowest(quat: jax.Array) -> jax.Array:
    rot = _quat_to_mat(quat)                      # root -> world
    world_mat = jnp.einsum("ij,gjk->gik", rot, mat)  # [G, 3, 3]
    centre_z = (pos @ rot.T)[:, 2]                # [G]
    zrow = world_mat[:, 2, :]                     # world z of each local axis, [G, 3]
    axial = jnp.abs(zrow[:, 2])
    radial = jnp.sqrt(jnp.clip(1.0 - axial**2, 0.0, 1.0))
    extent = jnp.where(
        is_sphere, size[:, 0],
        jnp.where(is_capsule, size[:, 0] + size[:, 1] * axial,
                  jnp.where(is_ellipsoid, jnp.sqrt(jnp.sum((size * zrow) ** 2, axis=-1)),
                            size[:, 0] * radial + size[:, 1] * axial)))  # cylinder
    return jnp.min(centre_z - extent)

  return lowest


def _quat_to_mat(q: jax.Array) -> jax.Array:
  w, x, y, z = q[0], q[1], q[2], q[3]
  return jnp.array([
      [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def sampler(mj_model: mujoco.MjModel) -> initial_states.Sampler:
  """Random orientation, joints at zero, lowest non-contacting height on the 1 cm grid."""
  lowest = lowest_point_fn(mj_model)
  root_adr = int(mj_model.jnt_qposadr[mj_model.joint("root").id])

  def sample(rng):
    quat = jax.random.normal(rng, (4,))
    quat = quat / jnp.linalg.norm(quat)
    # dm_control tries z = 0, .01, .02, ... and stops at the first z with no contact, i.e. the
    # first grid point with z + lowest > 0.
    z = HEIGHT_STEP * jnp.maximum(jnp.floor(-lowest(quat) / HEIGHT_STEP) + 1.0, 0.0)
    qpos = jnp.zeros(mj_model.nq, jnp.float32)
    qpos = qpos.at[root_adr + 2].set(z).at[root_adr + 3:root_adr + 7].set(quat)
    return initial_states.default_init(mj_model, qpos=qpos)

  return sample


def reward_fn(mj_model: mujoco.MjModel, speed: float):
  """`(data, action) -> (reward, metrics)`: dm_control's `Move.get_reward` on `step1`-ed data."""
  torso = mj_model.body("torso").id
  sensor = mj_model.sensor("velocimeter").id
  adr = int(mj_model.sensor_adr[sensor])

  def reward(data: mjx.Data, action: jax.Array):
    del action
    upright = pg_reward.tolerance(data.xmat[torso, 2, 2], bounds=(1.0, float("inf")),
                                  sigmoid="linear", margin=2.0, value_at_margin=0.0)
    move = pg_reward.tolerance(data.sensordata[adr], bounds=(speed, float("inf")), margin=speed,
                               value_at_margin=0.5, sigmoid="linear")
    return upright * move, {"reward/upright": upright, "reward/move": move}

  return reward
