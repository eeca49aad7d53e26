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
(`SOLVER_ITERATIONS`).

Contacts (`make_mj_model(..., contacts=)`): MJX (impl="jax") has no broadphase: it runs the
collision function of every geom pair in its static pair list on every substep and gives every
contact constraint rows, touching or not. It honours what MuJoCo C filters statically (same weld,
parent-child, contype/conaffinity, `<exclude>`), so its list equals C's candidate set: for
dm_control's model 159 pairs, 191 contacts (plane-capsule gives 2, plane-cylinder 3), 19 pairs
with the floor and 140 between robot geoms. "full" is that model, the reference. "pruned" (the
default) adds `<exclude>` for the 44 body pairs of EXCLUDED_BODY_PAIRS (60 geom pairs, all
robot-robot: diagonal legs, a foot or toe against the torso or its own thigh): 99 pairs, 123
contacts left. Evidence (scripts/quadruped_contacts.py; data: docs/results/quadruped_contacts.json):
- Rollouts in MuJoCo C from dm_control's initial states, walk and run, with dm_control's solver
  and with ours, 1000 episodes each (4 x 4M substeps) under iid, held, bang-bang, sinusoidal, OU,
  constant-corner and zero actions, with every pair checked within 5 cm after every substep: with
  dm_control's solver no robot-robot pair ever penetrates (closest 3.6 cm); with ours 6 pairs of
  same-side legs do (12 substeps in all). 27 pairs came within 5 cm in some run; none of them
  is excluded.
- Kinematics: a robot-robot distance depends on the joint angles only. Minimised (3 x 20,000
  random configurations + Powell from the 10 best, per pair) over every hinge up to 30 deg
  beyond its range with each leg's coupling (pitch + knee + ankle = 0) violated by up to 15 deg
  (about 2x the worst of dm_control's solver: 17 / 7 deg), every excluded pair stays >= 1.6 cm
  apart (the diagonal toes reach -3 cm there and are kept). Our 4-iteration solver lets the soft
  constraints give more (46 deg on a yaw, 37 deg of coupling, once); covering that too would
  leave only 19-24 pairs provably apart, so there the excluded set rests on the rollouts.
- MJX itself, 64 envs x 500 agent steps of random actions from the same states: excluded pairs
  stay >= 18 cm apart; qpos agree to 1.8e-7 after one agent step, then diverge as round-off
  does in this chaotic system (docs/PERF_NOTES.md has the chaos baseline).
Cost on the 2-core CPU at batch 64 (measured with one more pair excluded, the diagonal toes):
physics 1.5x faster, env step (physics + render + composite) 1.19x. contacts="full" (or
`with_contacts(task, "full")`) gives the exact model.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco.mjx._src import collision_driver
from mujoco_playground._src import reward as pg_reward

from mjx_infopower.envs import initial_states

# dm_control.suite.quadruped's _WALK_SPEED, _RUN_SPEED, _DEFAULT_TIME_LIMIT, _CONTROL_TIMESTEP
# (tests/test_quadruped.py checks them against it). Written out so that importing our envs does not
# import dm_control, whose renderer set-up warns without a display (it is imported when a quadruped
# model is built).
WALK_SPEED = 0.5
RUN_SPEED = 5
TIME_LIMIT = 20
CONTROL_TIMESTEP = 0.02
SOLVER_ITERATIONS = (4, 8)  # (iterations, ls_iterations); dm_control: (100, 50)
HEIGHT_STEP = 0.01  # dm_control raises the body in 1 cm increments


CONTACTS = ("full", "pruned")
# contacts="pruned" excludes the body pairs none of whose geom pairs can touch with every hinge up
# to PRUNE_JOINT_MARGIN_DEG beyond its range and each leg's coupling (pitch + knee + ankle = 0)
# violated by up to PRUNE_COUPLING_DEG (about twice the worst of dm_control's solver), and none of
# which came within 5 cm in 4,000 MuJoCo C episodes (module docstring, scripts/quadruped_contacts.py).
PRUNE_JOINT_MARGIN_DEG = 30.0
PRUNE_COUPLING_DEG = 15.0
EXCLUDED_BODY_PAIRS: tuple[tuple[str, str], ...] = (
    ("ankle_back_left", "ankle_front_right"), ("ankle_back_left", "hip_back_left"),
    ("ankle_back_left", "hip_front_right"), ("ankle_back_left", "knee_front_right"),
    ("ankle_back_left", "toe_front_right"), ("ankle_back_left", "torso"),
    ("ankle_back_right", "ankle_front_left"), ("ankle_back_right", "hip_back_right"),
    ("ankle_back_right", "hip_front_left"), ("ankle_back_right", "knee_front_left"),
    ("ankle_back_right", "toe_front_left"), ("ankle_back_right", "torso"),
    ("ankle_front_left", "hip_back_right"), ("ankle_front_left", "hip_front_left"),
    ("ankle_front_left", "knee_back_right"), ("ankle_front_left", "toe_back_right"),
    ("ankle_front_left", "torso"), ("ankle_front_right", "hip_back_left"),
    ("ankle_front_right", "hip_front_right"), ("ankle_front_right", "knee_back_left"),
    ("ankle_front_right", "toe_back_left"), ("ankle_front_right", "torso"),
    ("hip_back_left", "hip_front_right"), ("hip_back_left", "knee_front_right"),
    ("hip_back_left", "toe_back_left"), ("hip_back_left", "toe_front_right"),
    ("hip_back_right", "hip_front_left"), ("hip_back_right", "knee_front_left"),
    ("hip_back_right", "toe_back_right"), ("hip_back_right", "toe_front_left"),
    ("hip_front_left", "knee_back_right"), ("hip_front_left", "toe_back_right"),
    ("hip_front_left", "toe_front_left"), ("hip_front_right", "knee_back_left"),
    ("hip_front_right", "toe_back_left"), ("hip_front_right", "toe_front_right"),
    ("knee_back_left", "toe_front_right"), ("knee_back_right", "toe_front_left"),
    ("knee_front_left", "toe_back_right"), ("knee_front_right", "toe_back_left"),
    ("toe_back_left", "torso"), ("toe_back_right", "torso"),
    ("toe_front_left", "torso"), ("toe_front_right", "torso"),
)


def make_mj_model(speed: float, contacts: str = "pruned") -> mujoco.MjModel:
  """The MuJoCo model dm_control's quadruped walk (speed .5) / run (speed 5) loads.

  contacts="full": dm_control's model as is (the reference). "pruned": the same with
  `<exclude>` for EXCLUDED_BODY_PAIRS (never seen touching), so MJX checks 99 geom pairs, not 159.
  """
  if contacts not in CONTACTS:
    raise ValueError(f"contacts must be one of {CONTACTS}, got {contacts!r}")
  from dm_control.suite import common as dmc_common
  from dm_control.suite import quadruped as dmc_quadruped
  xml = dmc_quadruped.make_model(floor_size=TIME_LIMIT * speed, terrain=False,
                                 rangefinders=False, walls_and_ball=False)
  spec = mujoco.MjSpec.from_string(xml, dmc_common.ASSETS)
  if contacts == "pruned":
    for b1, b2 in EXCLUDED_BODY_PAIRS:
      spec.add_exclude(bodyname1=b1, bodyname2=b2)
  mj_model = spec.compile()
  mj_model.opt.iterations, mj_model.opt.ls_iterations = SOLVER_ITERATIONS
  return mj_model


def with_contacts(task, contacts: str):
  """A quadruped `tasks.TaskPhysics` rebuilt with `contacts` ("full" | "pruned"), e.g. to compare."""
  speed = WALK_SPEED if task.spec.name == "quadruped-walk" else RUN_SPEED
  mj_model = make_mj_model(speed, contacts)
  return dataclasses.replace(task, mj_model=mj_model, mjx_model=mjx.put_model(mj_model, impl="jax"),
                             sample_init=sampler(mj_model), reward=reward_fn(mj_model, speed))


def n_geom_pairs(mj_model: mujoco.MjModel) -> int:
  """Geom pairs MJX (impl="jax") collides on every substep (its static pair list)."""
  return sum(1 for _ in collision_driver.geom_pairs(mj_model))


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
    hi = jax.lax.Precision.HIGHEST                # no TF32 on GPU (renderer.py, ray directions)
    world_mat = jnp.einsum("ij,gjk->gik", rot, mat, precision=hi)  # [G, 3, 3]
    centre_z = jnp.matmul(pos, rot.T, precision=hi)[:, 2]          # [G]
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
