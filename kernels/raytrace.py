"""Pallas kernel: every ray's nearest primitive hit, all primitives fused in one pass per pixel block.

Why: on an H100 the XLA renderer costs ~2 us per 64x64 frame whether the scene has cartpole's few
primitives or walker's (BENCHMARKS.md, fifth session), i.e. ~1.6 KB of memory traffic per pixel:
XLA materialises per-type [P, n] intermediates (local rays, hit parameters) between its fusions.
This kernel keeps a block of rays in registers, loops over the scene's primitives (unrolled: the
types are static), and writes only (t, index) per ray: ~40 bytes of traffic per pixel.

The references it must equal are `mjx_infopower.render.renderer.trace` (nearest hit inside
[t_lo, t_hi], first index on ties) and `renderer.occluded` (any non-plane hit before max_t); the
intersection formulas are shared with them (`render/intersect.py`, evaluated here on `Vec3`s of
per-lane vectors and per-primitive scalars). tests/test_kernels.py compares both on random scenes
and rays, and checks that the kernel lowers to Triton for CUDA (on a CPU-only machine too).

Backends: Triton through Pallas on GPU; Pallas' interpreter elsewhere (CPU: tests only, slow).
Float32 only. vmap adds a grid axis (pallas_call's batching rule), so callers write per-frame code.
"""

from typing import Sequence

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from mjx_infopower.render import intersect
from mjx_infopower.render import scene as scene_lib

STRIDE = 16        # floats per primitive in the packed array: pos 3, rotation 9 (row-major), size 3, flag
_HEADER = STRIDE   # the first STRIDE floats: a shared ray origin (3), the camera rotation (9), pad


class Vec3:
  """A 3-vector of same-shaped arrays (or scalars) that `intersect`'s `hit_*` functions accept in
  place of a [..., 3] array: `v[..., i]` is component i; `/` is componentwise."""

  def __init__(self, x, y, z):
    self.c = (x, y, z)

  def __getitem__(self, key):
    if not (isinstance(key, tuple) and len(key) == 2 and key[0] is Ellipsis):
      raise TypeError(f"Vec3 supports only v[..., i], got {key!r}")
    return self.c[key[1]]

  def __truediv__(self, other):
    return Vec3(*(a / b for a, b in zip(self.c, other.c)))


def pack(pos, mat, size, origin=None, cam_mat=None, flags=None):
  """f32 [(N + 1) * STRIDE]: a header (the shared ray origin at [0:3], or zeros; the camera's
  rotation, row-major, at [3:12] when given) and N primitives of pos [N,3], mat [N,3,3]
  (world-from-local, MuJoCo's xmat), size [N,3] and one float of `flags` [N] (or 0) each."""
  n = pos.shape[0]
  assert pos.shape == (n, 3) and mat.shape == (n, 3, 3) and size.shape == (n, 3), (
      pos.shape, mat.shape, size.shape)
  header = jnp.zeros((STRIDE,), jnp.float32)
  if origin is not None:
    header = header.at[:3].set(origin.astype(jnp.float32))
  if cam_mat is not None:
    header = header.at[3:12].set(cam_mat.reshape(9).astype(jnp.float32))
  flags = jnp.zeros((n,), jnp.float32) if flags is None else flags.astype(jnp.float32)
  assert STRIDE == 16 and flags.shape == (n,), flags.shape
  body = jnp.concatenate([pos, mat.reshape(n, 9), size], 1).astype(jnp.float32)
  body = jnp.concatenate([body, flags[:, None]], 1)
  return jnp.concatenate([header, body.reshape(-1)])


def pad_pow2(x, fill=0.0):
  """1-D x padded to a power-of-two length (Triton blocks have power-of-two shapes)."""
  n = max(int(x.shape[0]), 1)
  return jnp.pad(x, (0, (1 << (n - 1).bit_length()) - x.shape[0]), constant_values=fill)


def local_ray(prm, j, o, d):
  """Ray `o + t d` (Vec3s of lanes) in primitive j's frame: (o_loc, d_loc, size, rotation), the
  rotation as its 9 row-major scalars (world-from-local); all read by scalar loads from `prm`."""
  base = _HEADER + j * STRIDE
  v = [prm[base + k] for k in range(15)]            # scalar loads: pos, rotation, size
  p, m, size = v[0:3], v[3:12], Vec3(*v[12:15])
  rel = [o.c[i] - p[i] for i in range(3)]
  # local frame = R^T (world - pos), R row-major: m[3 * row + col]
  o_loc = Vec3(*(rel[0] * m[i] + rel[1] * m[3 + i] + rel[2] * m[6 + i] for i in range(3)))
  d_loc = Vec3(*(d.c[0] * m[i] + d.c[1] * m[3 + i] + d.c[2] * m[6 + i] for i in range(3)))
  return o_loc, d_loc, size, m


def nearest_loop(prm, types, o, d, lo, hi, *, skip=(), strict_hi=False, visit=None, carry=None,
                 unroll=False):
  """Nearest hit of every lane's ray over the packed primitives, in registers: (best_t (+inf on
  a miss), best index (0 on a miss), carry). A hit counts when lo <= t <= hi (`strict_hi`:
  t < hi); types in `skip` are ignored. `visit(carry, closer, typ, t, o_loc, d_loc, size, m) ->
  carry` lets a caller keep more of the nearest primitive than its index (selected where
  `closer`, as best_t is). Each run of one type is a `fori_loop` (its type, hence its
  intersector, is static), or with `unroll` every primitive is inlined; both give the same
  result. The loop keeps the program linear in the number of primitives: unrolled, the
  interpreter's XLA:CPU compile grew superlinearly (quadruped: 3 min, 10 GB)."""
  best_t = jnp.full(lo.shape, jnp.inf, jnp.float32)
  best_i = jnp.zeros(lo.shape, jnp.int32)

  def one(j, typ, state):
    best_t, best_i, carry = state
    o_loc, d_loc, size, m = local_ray(prm, j, o, d)
    t = jnp.broadcast_to(intersect.HIT[typ](o_loc, d_loc, size), lo.shape)
    inside = (t >= lo) & ((t < hi) if strict_hi else (t <= hi))
    closer = inside & (t < best_t)
    best_t = jnp.where(closer, t, best_t)
    best_i = jnp.where(closer, j, best_i)
    if visit is not None:
      carry = visit(carry, closer, typ, t, o_loc, d_loc, size, m)
    return best_t, best_i, carry

  state = (best_t, best_i, carry)
  for typ, start, stop in scene_lib.type_runs(types):
    if typ in skip:
      continue
    if unroll or stop - start == 1:
      for j in range(start, stop):
        state = one(j, typ, state)
    else:
      state = jax.lax.fori_loop(start, stop, lambda j, s, typ=typ: one(j, typ, s), state)
  return state


def _kernel(*refs, types, skip, shared_origin, strict_hi, unroll):
  """One block of rays against every primitive; see `nearest_hit`."""
  if shared_origin:
    dx, dy, dz, lo_ref, hi_ref, prm, t_out, i_out = refs
  else:
    ox, oy, oz, dx, dy, dz, lo_ref, hi_ref, prm, t_out, i_out = refs
  d = Vec3(dx[...], dy[...], dz[...])
  o = Vec3(prm[0], prm[1], prm[2]) if shared_origin else Vec3(ox[...], oy[...], oz[...])
  best_t, best_i, _ = nearest_loop(prm, types, o, d, lo_ref[...], hi_ref[...], skip=skip,
                                   strict_hi=strict_hi, unroll=unroll)
  t_out[...] = best_t
  i_out[...] = best_i


def nearest_hit(types: Sequence[int], prims, dirs, t_lo, t_hi, origins=None, *,
                skip: Sequence[int] = (), strict_hi: bool = False, block: int = 512,
                interpret=None, unroll=None):
  """(t [P] with +inf on a miss, index [P] int32, 0 on a miss) of each ray's nearest hit.

  types: static mjtGeom of each of the N packed primitives; prims: `pack(...)` (the shared origin
  in its header when origins is None); dirs [P,3] world directions; origins None or [P,3];
  a hit counts when t_lo <= t <= t_hi ([P] each; `strict_hi`: t < t_hi); primitives whose type is
  in `skip` are ignored. Equals `renderer.trace` (origins None) and, with skip=(PLANE,),
  strict_hi and t_lo = 0, `renderer.occluded` as `t < max_t`. block: rays per program (a power of
  two); P is padded up to a multiple of it. interpret: None = Pallas' interpreter unless on GPU.
  unroll: inline every primitive (`nearest_loop`); None = on GPU (as timed there), loops in the
  interpreter.
  """
  types = tuple(int(t) for t in types)
  n_rays = dirs.shape[0]
  assert dirs.shape == (n_rays, 3), dirs.shape
  assert prims.shape == ((len(types) + 1) * STRIDE,), (prims.shape, len(types))
  assert block > 0 and block & (block - 1) == 0, f"block must be a power of two, got {block}"
  if interpret is None:
    interpret = jax.default_backend() != "gpu"
  if unroll is None:
    unroll = not interpret
  block = min(block, 1 << max(n_rays - 1, 0).bit_length())
  padded = -(-n_rays // block) * block

  def lanes(x, fill=0.0):
    x = x.astype(jnp.float32)
    return jnp.pad(x, (0, padded - n_rays), constant_values=fill)

  ray_args = [lanes(dirs[:, i]) for i in range(3)]
  if origins is not None:
    assert origins.shape == (n_rays, 3), origins.shape
    ray_args = [lanes(origins[:, i]) for i in range(3)] + ray_args
  # padded lanes get an empty [1, 0] window: they never hit
  ray_args += [lanes(jnp.broadcast_to(t_lo, (n_rays,)), 1.0),
               lanes(jnp.broadcast_to(t_hi, (n_rays,)), 0.0)]
  lane_spec = pl.BlockSpec((block,), lambda i: (i,))
  # Triton blocks have power-of-two shapes: pad the primitive array (read by scalar loads)
  prims = pad_pow2(prims.astype(jnp.float32))
  prm_spec = pl.BlockSpec(prims.shape, lambda i: (0,))
  params = None
  if not interpret:
    from jax.experimental.pallas import triton as pl_triton
    params = pl_triton.CompilerParams(num_warps=4, num_stages=1)
  kernel = lambda *refs: _kernel(*refs, types=types, skip=tuple(int(s) for s in skip),
                                 shared_origin=origins is None, strict_hi=strict_hi,
                                 unroll=bool(unroll))
  t, idx = pl.pallas_call(
      kernel,
      out_shape=(jax.ShapeDtypeStruct((padded,), jnp.float32),
                 jax.ShapeDtypeStruct((padded,), jnp.int32)),
      grid=(padded // block,),
      in_specs=[lane_spec] * len(ray_args) + [prm_spec],
      out_specs=(lane_spec, lane_spec),
      interpret=interpret,
      compiler_params=params,
      name="raytrace_nearest_hit",
  )(*ray_args, prims)
  return t[:n_rays], idx[:n_rays]


def occluded(types, prims, origins, dirs, max_t, **kw):
  """bool [P]: a non-plane primitive lies on each ray before max_t (`renderer.occluded`)."""
  t, _ = nearest_hit(types, prims, dirs, jnp.zeros_like(max_t), max_t, origins,
                     skip=(intersect.PLANE,), strict_hi=True, **kw)
  return t < max_t
