"""Physics stepping with up-to-date kinematics, as dm_control's `Physics.step` leaves them.

`mjx.step` is `forward` then `integrate`, so after it `xpos`, `xmat`, sensors etc. describe the
state *before* the last integration (one physics substep old). Playground's DMC ports compute their
rewards from those stale fields (up to 5e-3 off dm_control on walker-walk). dm_control instead
splits a step into `mj_step2` (actuation, acceleration, constraint solve, integrate: everything
that depends on `ctrl`) followed by `mj_step1` (positions, velocities and their sensors), so the
kinematics after a step belong to the new state.

We do the same: the invariant is that `data` has had `step1` applied. One substep is
`step1(step2(data))`, which costs exactly one `mjx.step` (a forward and an integration, in a
different order) and gives the same trajectory as `mjx.step` (tests/test_envs.py checks it).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx


def step1(m: mjx.Model, d: mjx.Data) -> mjx.Data:
  """`mj_step1`: kinematics, collision, velocities and the position/velocity sensors (ctrl-free)."""
  d = mjx.fwd_position(m, d)
  d = mjx.sensor_pos(m, d)
  d = mjx.fwd_velocity(m, d)
  d = mjx.sensor_vel(m, d)
  return d


def _integrate(m: mjx.Model, d: mjx.Data) -> mjx.Data:
  integrator = m.opt.integrator
  if integrator == mjx.IntegratorType.EULER:
    return mjx.euler(m, d)
  if integrator == mjx.IntegratorType.RK4:
    return mjx.rungekutta4(m, d)
  if integrator == mjx.IntegratorType.IMPLICITFAST:
    return mjx.implicit(m, d)
  raise NotImplementedError(f"integrator {integrator} is not supported by MJX")


def step2(m: mjx.Model, d: mjx.Data) -> mjx.Data:
  """`mj_step2`: actuation, acceleration, constraint solve, acceleration sensors, integration.

  Mirrors the second half of `mjx.forward` (including its no-constraint shortcut) and then
  integrates, so `step1(step2(d))` on a `step1`-ed `d` equals `mjx.step(d)` followed by `step1`.
  """
  d = mjx.fwd_actuation(m, d)
  d = mjx.fwd_acceleration(m, d)
  if d._impl.efc_J.size == 0:  # pylint: disable=protected-access  (same test as mjx.forward)
    d = d.replace(qacc=d.qacc_smooth)
  else:
    d = mjx.solve(m, d)
    d = mjx.sensor_acc(m, d)
  return _integrate(m, d)


def substep(m: mjx.Model, d: mjx.Data) -> mjx.Data:
  """One physics substep from a `step1`-ed state to a `step1`-ed state (cost: one mjx.step)."""
  return step1(m, step2(m, d))


def substeps(m: mjx.Model, d: mjx.Data, n: int) -> mjx.Data:
  """`n` (static) substeps with the controls already in `d.ctrl`."""
  if n == 0:
    return d
  return jax.lax.scan(lambda d, _: (substep(m, d), None), d, None, length=n)[0]


def is_penetrating(m: mjx.Model, d: mjx.Data) -> jax.Array:
  """True where any geom pair penetrates (dm_control's `ncon > 0` with zero margins).

  Runs kinematics and collision only (no dynamics): used to reject initial states.
  """
  d = mjx.kinematics(m, d)
  d = mjx.collision(m, d)
  dist = d.contact.dist
  if dist.size == 0:
    return jnp.zeros((), bool)
  return jnp.any(dist < 0.0)
