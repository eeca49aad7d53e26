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

import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjx_infopower.render import intersect
from mjx_infopower.render import scene as scene_lib
from mjx_infopower.render import shading
from mjx_infopower.render import tendon as tendon_lib


@dataclasses.dataclass(frozen=True)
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


def trace(sc: scene_lib.Scene, pos, mat, size, origins, dirs):
  """Ray parameters t [P, N] of every ray against every primitive (+inf on a miss).

  pos [N,3], mat [N,3,3], size [N,3] primitive poses and sizes; origins [3] (one shared origin,
  the camera: cheaper) or [P,3]; dirs [P,3] world directions.
  """
  n = pos.shape[0]
  if origins.ndim == 1:
    o_loc = jnp.einsum("nji,nj->ni", mat, origins[None] - pos)[None]   # [1, N, 3]
  else:
    o_loc = jnp.einsum("nji,pnj->pni", mat, origins[:, None] - pos[None])  # [P, N, 3]
  d_loc = jnp.einsum("nji,pj->pni", mat, dirs)                           # [P, N, 3]
  parts = [intersect.HIT[typ](o_loc[:, a:b], d_loc[:, a:b], size[a:b]) for typ, a, b in sc.slices]
  t = jnp.concatenate(parts, axis=1)
  t = jnp.broadcast_to(t, (dirs.shape[0], n))
  return t, o_loc, d_loc


def _normals(sc, obj, p_loc, mat_sel, size_sel):
  """World unit normals [P,3] of each pixel's hit on primitive obj [P] at local point p_loc."""
  size = size_sel
  typ = jnp.asarray(sc.type)[obj]
  n_loc = jnp.zeros_like(p_loc)
  for t in {s[0] for s in sc.slices}:
    n_loc = jnp.where((typ == t)[:, None], intersect.NORMAL[t](p_loc, size), n_loc)
  return jnp.einsum("pij,pj->pi", mat_sel, n_loc)


def pose(mx, d):
  """The minimal MJX pass the renderer needs after setting qpos: kinematics (geom/site poses),
  subtree centres of mass (tracking cameras and lights) and cameras. Much cheaper than
  mjx.forward; use it to draw a state without stepping physics."""
  d = mjx.kinematics(mx, d)
  d = mjx.com_pos(mx, d)
  return mjx.camlight(mx, d)


def make_renderer(mj_model: mujoco.MjModel, camera: int = 0, height: int = 64, width: int = 64,
                  shadows: bool = True) -> Renderer:
  """Builds a renderer for camera `camera` of `mj_model` at `height` x `width` pixels.

  shadows: one occlusion ray per shadow-casting model light (as MuJoCo draws shadow maps); costs
  one more pixels x primitives pass per such light. Static (fixes the program).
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
  pixel_angle = float(2.0 * np.tan(np.deg2rad(mj_model.cam_fovy[camera]) / 2.0) / height)
  rigid = slice(0, sc.n_rigid)
  gather = np.where(sc.source[rigid] == 0, sc.src_id[rigid], sc.ngeom + sc.src_id[rigid])
  gather = gather.astype(np.int32)
  P, N = height * width, sc.type.shape[0]
  has_tendons = sc.tendons.num_segments > 0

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
    t, o_loc, d_loc = trace(sc, pos, mat, size, cam_pos, dirs)
    assert t.shape == (P, N), (t.shape, (P, N))
    depth = t * depth_per_t[:, None]
    t = jnp.where((depth >= znear) & (depth <= zfar), t, jnp.inf)
    obj = jnp.argmin(t, axis=1)                                                 # [P]
    t_hit = jnp.take_along_axis(t, obj[:, None], axis=1)[:, 0]
    hit = jnp.isfinite(t_hit)
    t_hit = jnp.where(hit, t_hit, 0.0)
    d_sel = jnp.take_along_axis(d_loc, obj[:, None, None], axis=1)[:, 0]        # [P, 3]
    p_loc = o_loc[0][obj] + t_hit[:, None] * d_sel
    normal = _normals(sc, obj, p_loc, mat[obj], size[obj])
    normal = jnp.where(jnp.sum(normal * dirs, -1, keepdims=True) > 0.0, -normal, normal)
    point = cam_pos + t_hit[:, None] * dirs

    base = jnp.asarray(sc.rgb)[obj]
    if has_tendons:  # a tendon at its length limit takes MuJoCo's constraint colour
      limit = jnp.concatenate([jnp.zeros(sc.n_rigid, bool), taut])[obj]
      base = jnp.where(limit[:, None], jnp.asarray(sc.tendons.limit_rgb), base)
    textured = jnp.asarray(sc.tex_id)[obj] >= 0
    if np.any(sc.tex_id >= 0):
      cos_inc = jnp.maximum(jnp.abs(jnp.sum(normal * dirs, -1)), 0.05)
      footprint = t_hit * pixel_angle / cos_inc
      texel = shading.plane_texture(sc, obj, p_loc, footprint, size[obj])
      base = jnp.where(textured[:, None], base * texel, base)

    def occluded(origins, to_light, max_t):
      ts, _, _ = trace(sc, pos, mat, size, origins, to_light)
      return jnp.any(ts < max_t[:, None], axis=1)

    color = shading.shade(sc, lights, data, base, normal, point, dirs, obj,
                          occluded if shadows else None)
    color = jnp.where(hit[:, None], color, shading.sky(sc, dirs))
    rgb = jnp.round(jnp.clip(color, 0.0, 1.0) * 255.0).astype(jnp.uint8)
    seg = jnp.where(hit, jnp.asarray(sc.seg_id)[obj], -1).astype(jnp.int32)
    return {"rgb": rgb.reshape(height, width, 3), "segmentation": seg.reshape(height, width)}

  return Renderer(render=render, camera=int(camera), height=int(height), width=int(width),
                  floor_geom_ids=sc.floor_geom_ids, scene=sc, lights=lights)
