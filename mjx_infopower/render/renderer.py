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
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjx_infopower.render import cull as cull_lib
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
  impl: str = "xla"


IMPLS = ("auto", "xla", "pallas", "fused")


def resolve_impl(impl: str, cull: Optional[bool] = None, loop: Optional[bool] = None) -> str:
  """The implementation "auto" stands for: the whole-frame kernel on a GPU (walker-walk, B=8192,
  shadows: 6.4x the XLA renderer alone on an H100, env step composited 1.83x on an H200;
  BENCHMARKS.md), the XLA renderer elsewhere (Pallas only interprets on CPU, for tests) or when
  culling or the looped passes, which only the XLA renderer has, are asked for."""
  if impl != "auto":
    return impl
  return "fused" if jax.default_backend() == "gpu" and not cull and not loop else "xla"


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


def _local_rays(m, p, origins, dirs):
  """Ray origins and directions in the frames of primitives m [n,3,3], p [n,3]: [1 or P, n, 3],
  [P, n, 3]."""
  if origins.ndim == 1:
    o_loc = jnp.einsum("nji,nj->ni", m, origins[None] - p, precision=jax.lax.Precision.HIGHEST)[None]
  else:
    rel = origins[:, None] - p[None]                                   # [P, n, 3]
    o_loc = jnp.stack([sum(rel[..., j] * m[None, :, j, i] for j in range(3)) for i in range(3)], -1)
  # R^T d written as broadcast multiply-adds, not a dot: XLA fuses it into the intersector
  d_loc = jnp.stack([sum(dirs[:, None, j] * m[None, :, j, i] for j in range(3)) for i in range(3)], -1)
  return o_loc, d_loc


def _hits(typ, pos, mat, size, origins, dirs):
  """t [P, n]: rays (origins [3] or [P,3], dirs [P,3]) against n primitives of one type."""
  o_loc, d_loc = _local_rays(mat, pos, origins, dirs)
  t = intersect.HIT[typ](o_loc, d_loc, size)
  return jnp.broadcast_to(t, (dirs.shape[0], pos.shape[0]))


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
    t = _hits(typ, pos[a:b], mat[a:b], size[a:b], origins, dirs)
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
    t = _hits(typ, pos[a:b], mat[a:b], size[a:b], origins, dirs)
    out = out | jnp.any(t < max_t[:, None], axis=1)
  return out


def _one(x, j):
  """Primitive j (traced) of x [n, ...], as [1, ...]."""
  return jax.lax.dynamic_slice_in_dim(x, j, 1)


def _fold_primitives(sc: scene_lib.Scene, pos, mat, size, origins, dirs, init, fold, skip=()):
  """Folds fold(carry, t [P], j) over the primitives j in index order (types in `skip` left
  out), one `fori_loop` per run of one type: each iteration tests every ray against one
  primitive ([P] wide, vectorised over the batch under vmap)."""
  carry = init
  for typ, a, b in sc.slices:
    if typ in skip:
      continue
    def body(j, carry, typ=typ):
      t = _hits(typ, _one(pos, j), _one(mat, j), _one(size, j), origins, dirs)[:, 0]
      return fold(carry, t, j)
    carry = jax.lax.fori_loop(a, b, body, carry)
  return carry


def trace_loop(sc: scene_lib.Scene, pos, mat, size, origins, dirs, t_lo=None, t_hi=None):
  """`trace` as a loop over primitives, keeping the nearest hit, first index on ties.
  XLA:CPU drops optimization barriers before fusing, so in `trace`/`occluded` it fuses the
  producers of the rays (for shadow rays: the whole hit-point and light chain) into each [P, n]
  pass and recomputes them per primitive; the loop's carried and invariant operands are
  materialised once instead (2-core CPU, 32 frames: 1.8-4.7x faster renders with shadows,
  1.1-1.3x without; docs/PERF_NOTES.md)."""

  def nearest(best, t, j):
    if t_lo is not None:
      t = jnp.where((t >= t_lo) & (t <= t_hi), t, jnp.inf)
    closer = t < best[0]
    return jnp.where(closer, t, best[0]), jnp.where(closer, j, best[1])

  init = (jnp.full(dirs.shape[:1], jnp.inf, dirs.dtype), jnp.zeros(dirs.shape[:1], jnp.int32))
  return _fold_primitives(sc, pos, mat, size, origins, dirs, init, nearest)


def occluded_loop(sc: scene_lib.Scene, pos, mat, size, origins, dirs, max_t):
  """`occluded` as a loop over the non-plane primitives (see `trace_loop`)."""
  return _fold_primitives(sc, pos, mat, size, origins, dirs, jnp.zeros(dirs.shape[:1], bool),
                          lambda out, t, j: out | (t < max_t), skip=(intersect.PLANE,))


@dataclasses.dataclass(frozen=True, eq=False)  # holds arrays: hash and compare by identity
class Tiles:
  """Static tiling for culling: th x tw pixel tiles of an height x width image, their view
  pyramids (camera frame, `cull.tile_planes`) and k, the candidates per tile and type per chunk."""
  height: int
  width: int
  th: int
  tw: int
  planes: np.ndarray   # f32 [T, 4, 3]
  k: int

  def split(self, x):
    return cull_lib.to_tiles(x, self.height, self.width, self.th, self.tw)

  def merge(self, x):
    return cull_lib.from_tiles(x, self.height, self.width, self.th, self.tw)

  def culls(self, typ, n):
    """Whether n primitives of type typ are culled: planes (often infinite) never; a type with
    <= 2k primitives neither (measured on CPU: the mask and chunks cost more than they save)."""
    return typ != intersect.PLANE and n > 2 * self.k


def _culled(typ, tiles, mask, pos, mat, size, origins, dirs, init, reduce):
  """Folds reduce(carry, t [T,S,k], candidate indices [T,k]) over chunks of k candidates per
  tile of the primitives pos/mat/size [n,...] of one type that mask [T,n] lets through, in
  ascending index order; rays origins ([3] or [T,S,3]) and dirs [T,S,3] tiled. Chunk 0 always
  runs; further chunks (some tile has more than k candidates) in a while loop."""
  k = tiles.k
  count = jnp.sum(mask.astype(jnp.int32), axis=1)                              # [T]
  shared = origins.ndim == 1
  hits = jax.vmap(lambda p, m, s, o, d: _hits(typ, p, m, s, o, d),
                  in_axes=(0, 0, 0, None if shared else 0, 0))

  def chunk(c, carry):
    idx, valid = cull_lib.compact(mask, c, k)                                      # [T, k]
    t = hits(pos[idx], mat[idx], size[idx], origins, dirs)            # [T, S, k]
    return reduce(carry, jnp.where(valid[:, None, :], t, jnp.inf), idx)

  carry = chunk(0, init)
  _, carry = jax.lax.while_loop(lambda ca: jnp.any(count > ca[0] * k),
                                lambda ca: (ca[0] + 1, chunk(ca[0], ca[1])), (1, carry))
  return carry


def trace_culled(sc: scene_lib.Scene, tiles: Tiles, pos, mat, size, cam_pos, cam_mat, dirs, t_lo,
                 t_hi, barriers=True):
  """`trace` from the camera (cam_pos [3], cam_mat [3,3]) with screen-space culling: each tile's
  rays meet only the primitives whose bounding spheres meet its view pyramid. Same result as
  `trace` (same hits, same first-index tie-break). Types that `Tiles.culls` leaves out are
  traced against all of the tile's rays."""
  origins, dirs = _barrier((cam_pos, dirs), barriers)
  dirs_t, lo_t, hi_t = tiles.split(dirs), tiles.split(t_lo), tiles.split(t_hi)    # [T, S, ...]
  n_tiles, per_tile = lo_t.shape
  best = (jnp.full(lo_t.shape, jnp.inf, dirs.dtype), jnp.zeros(lo_t.shape, jnp.int32))

  def keep_nearest(best, t, idx):
    """Merges t [T,S,n] (candidates idx [T,n]) into best with `trace`'s tie-break."""
    t = jnp.where((t >= lo_t[..., None]) & (t <= hi_t[..., None]), t, jnp.inf)
    t_min, slot = _min_argmin(t.reshape(n_tiles * per_tile, -1))
    t_min, slot = t_min.reshape(lo_t.shape), slot.reshape(lo_t.shape)
    i_min = jnp.take_along_axis(idx, slot, axis=1)
    closer = t_min < best[0]
    return jnp.where(closer, t_min, best[0]), jnp.where(closer, i_min, best[1])

  for typ, a, b in sc.slices:
    if not tiles.culls(typ, b - a):
      t = _hits(typ, pos[a:b], mat[a:b], size[a:b], origins, dirs).reshape(-1, b - a)
      idx = jnp.broadcast_to(jnp.arange(a, b, dtype=jnp.int32), (n_tiles, b - a))
      best = keep_nearest(best, tiles.split(t), idx)
      continue
    mask = cull_lib.view_mask(jnp.asarray(tiles.planes), cam_pos, cam_mat, pos[a:b],
                          cull_lib.bounding_radius(typ, size[a:b]))
    best = _culled(typ, tiles, mask, pos[a:b], mat[a:b], size[a:b], origins, dirs_t, best,
                   lambda best, t, idx, a=a: keep_nearest(best, t, idx + a))
  return tiles.merge(best[0]), tiles.merge(best[1])


def occluded_culled(sc: scene_lib.Scene, tiles: Tiles, pos, mat, size, origins, dirs, max_t,
                    relevant, barriers=True):
  """`occluded` with per-tile culling of the shadow rays (`cull.shadow_mask`). Equal to
  `occluded` on the `relevant` [P] pixels; elsewhere it may miss occluders (callers ignore
  those pixels: sky, or surfaces facing away from the light)."""
  origins, dirs, max_t = _barrier((origins, dirs, max_t), barriers)
  o_t, d_t, m_t, rel_t = (tiles.split(x) for x in (origins, dirs, max_t, relevant))
  out = jnp.zeros(m_t.shape, bool)
  any_hit = lambda out, t, idx: out | jnp.any(t < m_t[..., None], axis=2)
  for typ, a, b in sc.slices:
    if typ == intersect.PLANE:
      continue
    if not tiles.culls(typ, b - a):
      t = _hits(typ, pos[a:b], mat[a:b], size[a:b], origins, dirs)
      out = out | tiles.split(jnp.any(t < max_t[:, None], axis=1))
      continue
    mask = cull_lib.shadow_mask(o_t, d_t, m_t, rel_t, pos[a:b], cull_lib.bounding_radius(typ, size[a:b]))
    out = _culled(typ, tiles, mask, pos[a:b], mat[a:b], size[a:b], o_t, d_t, out, any_hit)
  return tiles.merge(out)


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
                  shadows: bool = True, fusion_barriers: bool = True,
                  cull: Optional[bool] = None, cull_tile: int = 8, cull_k: int = 2,
                  impl: str = "auto", loop: Optional[bool] = None,
                  kernel_unroll: Optional[bool] = None) -> Renderer:
  """Builds a renderer for camera `camera` of `mj_model` at `height` x `width` pixels.

  shadows: one occlusion ray per shadow-casting model light (as MuJoCo draws shadow maps); costs
  one more pixels x primitives pass per such light. fusion_barriers: materialise per-pixel
  intermediates (ray inputs, the hit's pose and looks, normals) so XLA does not recompute them
  inside every consumer; measured 2-3x faster on CPU in the first session, though XLA:CPU
  removes the barriers before fusion (none is left in its optimised HLO), so they cannot stop
  fusion there (the loop form does); costs ~50 floats of memory traffic per pixel (measure both
  on GPU with scripts/bench_render.py --barriers both). cull: test each cull_tile x
  cull_tile tile of pixels only against the primitives whose bounding spheres can reach it, up
  to cull_k per type at a time (`trace_culled`, `occluded_culled`; same output as cull=False,
  the reference). loop: both ray passes as loops over primitives (`trace_loop`,
  `occluded_loop`). None picks by measurement (docs/PERF_NOTES.md, 2-core CPU, 32 frames,
  shadows): on XLA:CPU, culling for scenes with tendon segments (ball_in_cup: 342 frames/s
  culled, 252 looped) and the loop otherwise (quadruped 452 looped, 97 culled, 131 vectorised;
  walker 746 / 382 / 408); elsewhere neither (an H100 ran culling 2.6-3.6x slower: its per-tile
  gathers and overflow loop cost more than the skipped intersections; the loop is not measured
  on GPU). impl: "auto" (default, `resolve_impl`: "fused" on GPU, else "xla"); "xla" (the
  reference); "pallas": the primary and shadow ray passes as one
  kernel each (kernels/raytrace.py); "fused": the whole frame, shading included, as one kernel
  (kernels/render_fused.py). Both kernels are Triton on GPU and Pallas' slow interpreter
  elsewhere (CPU use is for tests); no culling with them. kernel_unroll ("fused" only): inline
  every primitive's test in the kernel (`render_fused.render`'s unroll; None: on a GPU for
  scenes of at most `render_fused.UNROLL_MAX_PRIMITIVES` primitives, rolled loops for larger ones,
  quadruped's and ball_in_cup's, and in the interpreter); a rolled kernel is smaller for Triton to
  compile. With impl="auto"
  it applies where "auto" picks the kernel and is ignored where it picks the XLA renderer, so
  one config serves GPU and CPU.
  All static (fix the program).
  """
  if impl not in IMPLS:
    raise ValueError(f"render.make_renderer: impl must be one of {IMPLS}, got {impl!r}")
  requested, impl = impl, resolve_impl(impl, cull, loop)
  if impl != "xla" and cull:
    raise ValueError(f"render.make_renderer: cull=True needs impl='xla' (the {impl} kernel tests "
                     "every primitive per ray block itself)")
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
  on_cpu = impl == "xla" and jax.default_backend() == "cpu"
  if cull is None:  # 2-core CPU, B=32, shadows: culling wins only on ball_in_cup's string
    cull = on_cpu and sc.tendons.num_segments > 0
  if loop is None:
    loop = on_cpu and not cull
  if loop and (cull or impl != "xla"):
    raise ValueError("render.make_renderer: loop=True needs impl='xla' and cull=False")
  if kernel_unroll is not None and impl != "fused" and requested != "auto":
    # (where "auto" chose the XLA renderer, the CPU, there is nothing to unroll: ignored)
    raise ValueError(f"render.make_renderer: kernel_unroll is for impl='fused', not {impl!r}")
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
  th, tw = cull_lib.divisor_at_most(height, cull_tile), cull_lib.divisor_at_most(width, cull_tile)
  tiles = Tiles(height=height, width=width, th=th, tw=tw, k=int(cull_k),
                planes=cull_lib.tile_planes(float(mj_model.cam_fovy[camera]), height, width, th, tw))
  cull = cull and any(tiles.culls(typ, b - a) for typ, a, b in sc.slices)  # else: no gain
  if impl == "pallas":
    from kernels import raytrace  # pylint: disable=g-import-not-at-top  (imports render)
    types = tuple(int(t) for t in sc.type)
  if impl == "fused":
    from kernels import raytrace, render_fused  # pylint: disable=g-import-not-at-top
    fused = render_fused.make_static(sc, lights, rays_cam, t_lo, t_hi, shadows=shadows,
                                     pixel_angle=pixel_angle)
  vertex_lit = shading.vertex_lit(sc, lights)   # static: any plane lit per vertex

  def frame(color, seg):
    """Colours [P, 3] in [0, 1] (clipped) and labels [P] as the renderer's output images."""
    rgb = jnp.round(jnp.clip(color, 0.0, 1.0) * 255.0).astype(jnp.uint8)
    return {"rgb": rgb.reshape(height, width, 3), "segmentation": seg.reshape(height, width)}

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
    if impl == "fused":
      flags = jnp.concatenate([jnp.zeros(sc.n_rigid), taut]) if has_tendons else None
      prims = raytrace.pack(pos, mat, size, cam_pos, cam_mat, flags)
      if lights.mode.shape[0]:
        light_xform = jnp.concatenate(shading.light_poses(lights, data), axis=1)    # [L, 6]
      else:
        light_xform = jnp.zeros((0, 6), jnp.float32)
      return frame(*render_fused.render(fused, prims, light_xform, unroll=kernel_unroll))
    # HIGHEST: on a GPU the default lets this [P,3]x[3,3] product run in TF32 (10-bit mantissa),
    # which moved 0.26% of walker RGB values by >1 vs the CPU (scripts/check_render_impls.py)
    dirs = jnp.einsum("ij,pj->pi", cam_mat, rays_cam, precision=jax.lax.Precision.HIGHEST)  # [P,3]
    if impl == "pallas":
      prims = raytrace.pack(pos, mat, size, cam_pos)
      t_hit, obj = raytrace.nearest_hit(types, prims, dirs, jnp.asarray(t_lo), jnp.asarray(t_hi))
    elif loop:
      t_hit, obj = trace_loop(sc, pos, mat, size, cam_pos, dirs, jnp.asarray(t_lo), jnp.asarray(t_hi))
    elif cull:
      t_hit, obj = trace_culled(sc, tiles, pos, mat, size, cam_pos, cam_mat, dirs, t_lo, t_hi,
                                fusion_barriers)
    else:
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
      if impl == "pallas":
        return raytrace.occluded(types, prims, origins, to_light, max_t)
      if loop:
        return occluded_loop(sc, pos, mat, size, origins, to_light, max_t)
      if not cull:
        return occluded(sc, pos, mat, size, origins, to_light, max_t, fusion_barriers)
      # shading ignores shadows of sky pixels and of surfaces facing away (n.l <= 0): margin
      relevant = hit & (intersect.dot3(normal, to_light) > -1e-4)
      return occluded_culled(sc, tiles, pos, mat, size, origins, to_light, max_t, relevant,
                             fusion_barriers)

    vertices = None
    if vertex_lit:
      vertices = shading.plane_vertices(p_loc, pos_sel, mat_sel, size_sel,
                                        attr["type"][:, 0].astype(jnp.int32) == intersect.PLANE)
    color = shading.shade(lights, data, attr, base, normal, point, dirs, cam_pos, cam_mat[:, 2],
                          shadow if shadows else None, vertices)
    color = jnp.where(hit[:, None], color, shading.sky(sc, dirs))
    return frame(color, jnp.where(hit, attr["seg_id"][:, 0].astype(jnp.int32), -1))

  return Renderer(render=render, camera=int(camera), height=int(height), width=int(width),
                  floor_geom_ids=sc.floor_geom_ids, scene=sc, lights=lights, impl=impl)
