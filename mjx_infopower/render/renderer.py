"""Batched pure-JAX ray caster of MJX states: RGB and geom segmentation, one camera (issue 2 item 4).

`make_renderer(mj_model, camera, height, width)` reads the static scene once (host side) and returns
a `Renderer` whose `render(data)` is pure: it casts one ray per pixel against every visible
primitive at once (arrays [P, N], P pixels, N primitives; each type's intersector runs only on its
own slice of primitives), keeps the nearest hit, and shades it (see `shading.py`). `data` is one
`mjx.Data` after kinematics (no batch dim; vmap it). Cost: O(P * N) per frame, plus O(P * N) per
shadow-casting light when `shadows=True`.

Segmentation labels: geom id for geoms, -1 for sky / background, `ngeom + site id` for the (few)
sites MuJoCo shows by default (e.g. finger's tip and target) and `ngeom + nsite + tendon id` for
spatial tendons (ball_in_cup's string, see `tendon.py`), so none is mistaken for background. Mesh
and height-field geoms have no intersector: a visible one raises a clear error.
"""

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjx_infopower.render import intersect
from mjx_infopower.render import scene as scene_lib
from mjx_infopower.render import shading
from mjx_infopower.render import tendon as tendon_lib


@dataclasses.dataclass(frozen=True, eq=False)  # holds arrays: hash and compare by identity
class Renderer:
  """Static renderer; `render(data) -> {"rgb": uint8[H,W,3], "segmentation": int32[H,W]}`."""
  render: Callable
  camera: int
  height: int
  width: int
  floor_geom_ids: tuple
  scene: scene_lib.Scene
  lights: scene_lib.Lights


def camera_rays(fovy_deg: float, height: int, width: int) -> np.ndarray:
  """Unit ray directions [H*W, 3] in the camera frame (looks along -z, y up, row 0 at the top)."""
  half_h = np.tan(np.deg2rad(fovy_deg) / 2.0)
  half_w = half_h * width / height
  x = (2.0 * (np.arange(width) + 0.5) / width - 1.0) * half_w
  y = (1.0 - 2.0 * (np.arange(height) + 0.5) / height) * half_h
  xx, yy = np.meshgrid(x, y)  # [H, W], rows top to bottom
  d = np.stack([xx, yy, -np.ones_like(xx)], axis=-1).reshape(-1, 3)
  return (d / np.linalg.norm(d, axis=-1, keepdims=True)).astype(np.float32)


def _min_argmin(t):
  """(min, argmin) over axis 1 of t [P, n] in one variadic reduction (fuses with its producer)."""
  idx = jax.lax.broadcasted_iota(jnp.int32, t.shape, 1)

  def pick(a, b):
    (ta, ia), (tb, ib) = a, b
    first = (ta < tb) | ((ta == tb) & (ia < ib))
    return jnp.where(first, ta, tb), jnp.where(first, ia, ib)

  return jax.lax.reduce((t, idx), (jnp.array(jnp.inf, t.dtype), jnp.array(0, jnp.int32)), pick,
                        (1,))


def _local_rays(mat, pos, origins, dirs, a, b):
  """Ray origins and directions in the frames of primitives a:b: [1 or P, n, 3], [P, n, 3]."""
  m, p = mat[a:b], pos[a:b]
  if origins.ndim == 1:
    o_loc = jnp.einsum("nji,nj->ni", m, origins[None] - p)[None]
  else:
    rel = origins[:, None] - p[None]                                   # [P, n, 3]
    o_loc = jnp.stack([sum(rel[..., j] * m[None, :, j, i] for j in range(3)) for i in range(3)], -1)
  # R^T d written as broadcast multiply-adds, not a dot: XLA fuses it into the intersector
  d_loc = jnp.stack([sum(dirs[:, None, j] * m[None, :, j, i] for j in range(3)) for i in range(3)], -1)
  return o_loc, d_loc


def _barrier(x, on):
  """Materialises x (stops XLA fusing, and so recomputing, its producers into every consumer)."""
  return jax.lax.optimization_barrier(x) if on else x


def trace(sc: scene_lib.Scene, pos, mat, size, origins, dirs, t_lo=None, t_hi=None,
          barriers=True):
  """Nearest hit of every ray: t [P] (+inf on a miss) and primitive index [P].

  pos [N,3], mat [N,3,3], size [N,3] primitive poses and sizes; origins [3] (one shared origin,
  the camera: cheaper) or [P,3]; dirs [P,3] world directions; hits outside [t_lo, t_hi] ([P]
  each, optional) are ignored. Each type's intersector runs on its own primitives and is reduced
  right away, so no [P, N] array needs to exist in memory.
  """
  n_rays = dirs.shape[0]
  origins, dirs = _barrier((origins, dirs), barriers)  # see `occluded`
  best_t = jnp.full((n_rays,), jnp.inf, dirs.dtype)
  best_i = jnp.zeros((n_rays,), jnp.int32)
  for typ, a, b in sc.slices:
    o_loc, d_loc = _local_rays(mat, pos, origins, dirs, a, b)
    t = intersect.HIT[typ](o_loc, d_loc, size[a:b])
    t = jnp.broadcast_to(t, (n_rays, b - a))
    if t_lo is not None:
      t = jnp.where((t >= t_lo[:, None]) & (t <= t_hi[:, None]), t, jnp.inf)
    t_min, i_min = _min_argmin(t)
    closer = t_min < best_t
    best_t = jnp.where(closer, t_min, best_t)
    best_i = jnp.where(closer, i_min + a, best_i)
  return best_t, best_i


def occluded(sc: scene_lib.Scene, pos, mat, size, origins, dirs, max_t, barriers=True):
  """bool [P]: whether anything lies on each ray before max_t [P] (shadow rays).

  Planes receive shadows but cast none (in DMC they are floors and low walls, lit from above):
  that saves their share of this pass."""
  out = jnp.zeros(dirs.shape[:1], bool)
  # materialise the per-pixel inputs: without the barrier XLA fuses (and so recomputes) the whole
  # shading chain that produced them inside the [P, n] loops below
  origins, dirs, max_t = _barrier((origins, dirs, max_t), barriers)
  for typ, a, b in sc.slices:
    if typ == intersect.PLANE:
      continue
    o_loc, d_loc = _local_rays(mat, pos, origins, dirs, a, b)
    t = intersect.HIT[typ](o_loc, d_loc, size[a:b])
    out = out | jnp.any(t < max_t[:, None], axis=1)
  return out


def _normals(sc, typ, p_loc, mat_sel, size):
  """World unit normals [P,3] of each pixel's hit, on a primitive of type typ [P] with rotation
  mat_sel [P,3,3] and size [P,3], at local point p_loc [P,3]."""
  n_loc = jnp.zeros_like(p_loc)
  for t in {s[0] for s in sc.slices}:
    n_loc = jnp.where((typ == t)[:, None], intersect.NORMAL[t](p_loc, size), n_loc)
  return _matvec(mat_sel, n_loc)


def _matvec(m, v, transpose=False):
  """Batched 3x3 @ 3-vector as multiply-adds (tiny dots fuse badly on CPU): [P,3,3], [P,3]."""
  if transpose:
    m = jnp.swapaxes(m, -1, -2)
  return jnp.stack([sum(m[..., i, j] * v[..., j] for j in range(3)) for i in range(3)], -1)


def pose(mx, d):
  """The minimal MJX pass the renderer needs after setting qpos: kinematics (geom/site poses),
  subtree centres of mass (tracking cameras and lights) and cameras. Much cheaper than
  mjx.forward; use it to draw a state without stepping physics."""
  d = mjx.kinematics(mx, d)
  d = mjx.com_pos(mx, d)
  return mjx.camlight(mx, d)


def make_renderer(mj_model: mujoco.MjModel, camera: int = 0, height: int = 64, width: int = 64,
                  shadows: bool = True, fusion_barriers: bool = True) -> Renderer:
  """Builds a renderer for camera `camera` of `mj_model` at `height` x `width` pixels.

  shadows: one occlusion ray per shadow-casting model light (as MuJoCo draws shadow maps); costs
  one more pixels x primitives pass per such light. fusion_barriers: materialise per-pixel
  intermediates (ray inputs, the hit's pose and looks, normals) so XLA does not recompute them
  inside every consumer; 2-3x faster on CPU, costs ~50 floats of memory traffic per pixel (measure
  both on GPU with scripts/bench_render.py --barriers both). Both static (fix the program).
  """
  if not isinstance(mj_model, mujoco.MjModel):
    raise TypeError(f"render.make_renderer: need a mujoco.MjModel, got {type(mj_model).__name__}")
  if not 0 <= camera < mj_model.ncam:
    raise ValueError(f"render.make_renderer: camera {camera} out of range; model has {mj_model.ncam}")
  if height <= 0 or width <= 0:
    raise ValueError(f"render.make_renderer: image size must be positive, got {height}x{width}")
  if np.any(mj_model.cam_sensorsize[camera] > 0):
    raise ValueError(f"render.make_renderer: camera {camera} uses sensorsize/intrinsics; only fovy "
                     "cameras are supported")
  sc = scene_lib.make_scene(mj_model)
  lights = scene_lib.make_lights(mj_model)
  rays_cam = camera_rays(float(mj_model.cam_fovy[camera]), height, width)   # [P, 3]
  znear = float(mj_model.vis.map.znear * mj_model.stat.extent)
  zfar = float(mj_model.vis.map.zfar * mj_model.stat.extent)
  depth_per_t = -rays_cam[:, 2]                                            # [P]
  t_lo, t_hi = znear / depth_per_t, zfar / depth_per_t                     # clip planes, as t
  pixel_angle = float(2.0 * np.tan(np.deg2rad(mj_model.cam_fovy[camera]) / 2.0) / height)
  rigid = slice(0, sc.n_rigid)
  gather = np.where(sc.source[rigid] == 0, sc.src_id[rigid], sc.ngeom + sc.src_id[rigid])
  gather = gather.astype(np.int32)
  P, N = height * width, sc.type.shape[0]
  has_tendons = sc.tendons.num_segments > 0
  table = scene_lib.attribute_table(sc)

  def render(data):
    pos = jnp.concatenate([data.geom_xpos, data.site_xpos], axis=0)[gather]     # [n_rigid, 3]
    mat = jnp.concatenate([data.geom_xmat, data.site_xmat], axis=0)[gather]
    mat = mat.reshape(-1, 3, 3)
    size = jnp.asarray(sc.size[rigid])
    if has_tendons:
      t_pos, t_mat, t_size, taut = tendon_lib.segments(sc.tendons, data.site_xpos)
      pos = jnp.concatenate([pos, t_pos])
      mat = jnp.concatenate([mat, t_mat])
      size = jnp.concatenate([size, t_size])
    assert pos.shape == (N, 3) and mat.shape == (N, 3, 3), (pos.shape, mat.shape, N)
    cam_pos = data.cam_xpos[camera]
    cam_mat = data.cam_xmat[camera].reshape(3, 3)
    dirs = jnp.einsum("ij,pj->pi", cam_mat, rays_cam)                           # [P, 3]
    t_hit, obj = trace(sc, pos, mat, size, cam_pos, dirs, t_lo, t_hi, fusion_barriers)
    assert t_hit.shape == (P,) and obj.shape == (P,), (t_hit.shape, obj.shape, P)
    hit = jnp.isfinite(t_hit)
    t_hit = jnp.where(hit, t_hit, 0.0)
    # one row gather each for the hit primitive's pose and its looks
    dyn = jnp.concatenate([pos, mat.reshape(N, 9), size], axis=1)[obj]          # [P, 15]
    pos_sel, mat_sel, size_sel = dyn[:, :3], dyn[:, 3:12].reshape(P, 3, 3), dyn[:, 12:]
    row = jnp.asarray(table)[obj]                                               # [P, 18]
    dyn, row = _barrier((dyn, row), fusion_barriers)  # gather once, not once per use
    attr = {k: row[:, sl] for k, sl in scene_lib.COLUMNS.items()}
    point = cam_pos + t_hit[:, None] * dirs
    p_loc = _matvec(mat_sel, point - pos_sel, transpose=True)                   # [P, 3]
    normal = _normals(sc, attr["type"][:, 0].astype(jnp.int32), p_loc, mat_sel, size_sel)
    n_dot_d = intersect.dot3(normal, dirs)
    normal = jnp.where(n_dot_d[:, None] > 0.0, -normal, normal)
    normal, point, p_loc = _barrier((normal, point, p_loc), fusion_barriers)

    base = attr["rgb"]
    if has_tendons:  # a tendon at its length limit takes MuJoCo's constraint colour
      limit = jnp.concatenate([jnp.zeros(sc.n_rigid, bool), taut])[obj]
      base = jnp.where(limit[:, None], jnp.asarray(sc.tendons.limit_rgb), base)
    if np.any(sc.tex_id >= 0):
      textured = attr["tex_id"][:, 0] >= 0
      cos_inc = jnp.maximum(jnp.abs(n_dot_d), 0.05)
      footprint = t_hit * pixel_angle / cos_inc
      texel = shading.plane_texture(sc, attr, p_loc, footprint, size_sel)
      base = jnp.where(textured[:, None], base * texel, base)

    def shadow(origins, to_light, max_t):
      return occluded(sc, pos, mat, size, origins, to_light, max_t, fusion_barriers)

    color = shading.shade(lights, data, attr, base, normal, point, dirs,
                          shadow if shadows else None)
    color = jnp.where(hit[:, None], color, shading.sky(sc, dirs))
    rgb = jnp.round(jnp.clip(color, 0.0, 1.0) * 255.0).astype(jnp.uint8)
    seg = jnp.where(hit, attr["seg_id"][:, 0].astype(jnp.int32), -1)
    return {"rgb": rgb.reshape(height, width, 3), "segmentation": seg.reshape(height, width)}

  return Renderer(render=render, camera=int(camera), height=int(height), width=int(width),
                  floor_geom_ids=sc.floor_geom_ids, scene=sc, lights=lights)
