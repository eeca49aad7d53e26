"""Spatial tendons drawn as chains of capsules, as MuJoCo's mjv_addGeoms draws them.

Only site-to-site spatial tendons are drawn (fixed tendons are invisible in MuJoCo too). A
two-site string-like tendon under gravity (ball_in_cup's string) hangs as a catenary when slack
(mjv_catenary: numslices + 1 points, a hanging-bead approximation when near vertical) and is a
straight line when taut; other tendons are straight segments between their sites. Every tendon
gets a fixed number of segments, so shapes stay static: catenary tendons `numslices`, others
(number of sites - 1).
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_infopower.render import intersect

_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], np.float32)


@dataclasses.dataclass(frozen=True, eq=False)  # holds arrays: hash and compare by identity
class Tendons:
  """T visible tendons; S segments in all. Segment k belongs to tendon seg_tendon[k]."""
  sites: tuple            # per tendon: tuple of site ids along it
  catenary: tuple         # per tendon: bool, drawn as a catenary when slack
  length: np.ndarray      # f32 [T]: rope length (range upper bound) for catenaries
  width: np.ndarray       # f32 [T]: capsule radius
  rgb: np.ndarray         # f32 [S, 3]
  seg_id: np.ndarray      # int32 [S]: segmentation label ngeom + nsite + tendon id
  npoints: int            # catenary points (numslices + 1)
  up: np.ndarray          # f32 [3]: unit vector against gravity
  limit_rgb: np.ndarray   # f32 [3]: colour of a tendon at its length limit (vis.rgba.constraint)

  @property
  def num_segments(self) -> int:
    return int(self.rgb.shape[0])


def make_tendons(m: mujoco.MjModel, visible_groups: int) -> Tendons:
  """Finds the visible spatial tendons; raises on tendons wrapping geoms or pulleys."""
  sites, cat, length, width, rgb, seg = [], [], [], [], [], []
  npoints = int(m.vis.quality.numslices) + 1
  actuated = {int(m.actuator_trnid[i, 0]) for i in range(m.nu)
              if m.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_TENDON}
  gravity = np.asarray(m.opt.gravity, np.float64)
  has_gravity = (not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_GRAVITY
                 and np.linalg.norm(gravity) > mujoco.mjMINVAL)
  for i in range(m.ntendon):
    adr, num = int(m.tendon_adr[i]), int(m.tendon_num[i])
    types = m.wrap_type[adr:adr + num]
    if np.all(types == mujoco.mjtWrap.mjWRAP_JOINT):
      continue  # fixed tendon: nothing to draw
    rgba = np.asarray(m.tendon_rgba[i], np.float32)
    if m.tendon_matid[i] >= 0 and np.allclose(rgba, _DEFAULT_RGBA):
      rgba = np.asarray(m.mat_rgba[m.tendon_matid[i]], np.float32)
    if m.tendon_group[i] >= visible_groups or rgba[3] <= 0:
      continue
    if not np.all(types == mujoco.mjtWrap.mjWRAP_SITE):
      name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_TENDON, i) or f"tendon {i}"
      raise ValueError(f"render: visible tendon {name!r} wraps geoms or pulleys; only site-to-site "
                       "tendons are drawn. Hide it (group >= 3 or alpha 0).")
    limited_constraint = (m.tendon_stiffness[i] == 0 and m.tendon_limited[i]
                          and m.tendon_range[i, 0] == 0)
    is_cat = bool(has_gravity and num == 2 and limited_constraint and m.tendon_damping[i] == 0
                  and m.tendon_frictionloss[i] == 0 and i not in actuated)
    nseg = npoints - 1 if is_cat else num - 1
    sites.append(tuple(int(s) for s in m.wrap_objid[adr:adr + num]))
    cat.append(is_cat)
    length.append(m.tendon_range[i, 1])
    width.append(m.tendon_width[i])
    rgb += [rgba[:3]] * nseg
    seg += [m.ngeom + m.nsite + i] * nseg
  up = -gravity / max(np.linalg.norm(gravity), 1e-12)
  return Tendons(sites=tuple(sites), catenary=tuple(cat), length=np.array(length, np.float32),
                 width=np.array(width, np.float32), rgb=np.array(rgb, np.float32).reshape(-1, 3),
                 seg_id=np.array(seg, np.int32), npoints=npoints, up=up.astype(np.float32),
                 limit_rgb=np.asarray(m.vis.rgba.constraint[:3], np.float32))


def _solve_catenary(v, h, length, iters=30):
  """Flatness b of the catenary through (0,0), (h,v) of the given length (mjv_catenary's solver:
  Newton on the change of variables of math.stackexchange.com/a/1002996, with backtracking)."""
  intercept = 1.0 / jnp.sqrt(jnp.maximum(jnp.sqrt(length ** 2 - v ** 2) / h - 1.0, 1e-12))

  def residual(b):
    a = 0.5 / b
    s = jnp.sinh(a)
    return 1.0 / jnp.sqrt(jnp.maximum(2 * b * s - 1.0, 1e-12)) - intercept, (a * jnp.cosh(a) - s) \
        * jnp.maximum(2 * b * s - 1.0, 1e-12) ** -1.5

  def step(_, b):
    res, grad = residual(b)
    dx = -res / jnp.where(jnp.abs(grad) > 1e-12, grad, 1e-12)
    for _ in range(6):  # backtracking: halve while it does not improve (and keep b > 0)
      new = b + dx
      bad = (new <= 0) | (jnp.abs(residual(jnp.maximum(new, 1e-6))[0]) >= jnp.abs(res))
      dx = jnp.where(bad, 0.5 * dx, dx)
    return jnp.maximum(b + dx, 1e-6)

  return jax.lax.fori_loop(0, iters, step, intercept / np.sqrt(24.0))


def catenary_points(x0, x1, up, length, n):
  """n points [n, 3] of a string of `length` hanging between x0 and x1 (straight when taut)."""
  x01 = x1 - x0
  dist = jnp.linalg.norm(x01)
  dot = lambda a, b: jnp.dot(a, b, precision=jax.lax.Precision.HIGHEST)  # no TF32 on GPU
  across = x01 - up * dot(up, x01)
  norm = jnp.linalg.norm(across)
  across = jnp.where(norm < mujoco.mjMINVAL, 0.0, across / jnp.maximum(norm, 1e-12))
  h = dot(x01, across)
  v = dot(x01, up)
  s = jnp.arange(n, dtype=x0.dtype) / (n - 1)
  straight = x0 + s[:, None] * x01
  # hanging bead (near vertical): polyline x0 -> bead -> x1 resampled at n points
  d_up = -0.5 * (jnp.sqrt(jnp.maximum(length ** 2 - h ** 2, 0.0)) - v)
  d_across = h * d_up / jnp.where(jnp.abs(2 * d_up - v) > 1e-12, 2 * d_up - v, 1e-12)
  bead = x0 + up * d_up + across * d_across
  s2 = 2.0 * s[:, None]
  beads = jnp.where(s2 <= 1.0, x0 + s2 * (bead - x0), bead + (s2 - 1.0) * (x1 - bead))
  # full catenary
  h_safe = jnp.maximum(h, 1e-9)
  v_safe = jnp.clip(v, -0.999 * length, 0.999 * length)
  bh = _solve_catenary(v_safe, h_safe, length) * h_safe
  h_off = -0.5 * (jnp.log((length + v_safe) / (length - v_safe)) * bh - h_safe)
  v_off = -jnp.cosh(h_off / bh) * bh
  horiz = jnp.arange(n, dtype=x0.dtype) * h_safe / n
  vert = bh * jnp.cosh((horiz - h_off) / bh) + v_off
  full = x0 + across * horiz[:, None] + up * vert[:, None]
  full = full.at[0].set(x0).at[-1].set(x1)
  hanging = jnp.where(length > 100.0 * h, beads, full)
  return jnp.where(dist > length, straight, hanging)


def segments(td: Tendons, site_xpos):
  """Capsule poses of all tendon segments: pos [S,3], mat [S,3,3], size [S,3], taut [S] bool."""
  a, b, taut = [], [], []
  for k, sids in enumerate(td.sites):
    pts = site_xpos[np.array(sids)]
    if td.catenary[k]:
      length = td.length[k]
      pts = catenary_points(pts[0], pts[1], jnp.asarray(td.up), length, td.npoints)
      at_limit = jnp.linalg.norm(pts[-1] - pts[0]) >= length
    else:
      at_limit = jnp.array(False)
    a.append(pts[:-1])
    b.append(pts[1:])
    taut.append(jnp.broadcast_to(at_limit, (pts.shape[0] - 1,)))
  a, b = jnp.concatenate(a), jnp.concatenate(b)
  radius = np.concatenate([np.full(len(s) - 1 if not c else td.npoints - 1, w, np.float32)
                           for s, c, w in zip(td.sites, td.catenary, td.width)])
  vec = b - a
  half = 0.5 * jnp.linalg.norm(vec, axis=-1)
  z = jnp.where(half[:, None] > 1e-9, vec / jnp.maximum(2 * half, 1e-9)[:, None],
                jnp.array([0.0, 0.0, 1.0]))
  helper = jnp.where(jnp.abs(z[:, :1]) < 0.9, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
  x = jnp.cross(helper, z)
  x = x / jnp.linalg.norm(x, axis=-1, keepdims=True)
  y = jnp.cross(z, x)
  mat = jnp.stack([x, y, z], axis=-1)  # columns are the local axes
  size = jnp.stack([jnp.asarray(radius), half, jnp.zeros_like(half)], axis=-1)
  return 0.5 * (a + b), mat, size, jnp.concatenate(taut)


TYPE = intersect.CAPSULE
