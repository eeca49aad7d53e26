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

STRIDE = 16        # floats per primitive in the packed array: pos 3, rotation 9 (row-major), size 3, pad
_HEADER = STRIDE   # the first STRIDE floats: a shared ray origin (3), then padding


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


def pack(pos, mat, size, origin=None):
  """f32 [(N + 1) * STRIDE]: a header (the shared ray origin, or zeros) and N primitives of
  pos [N,3], mat [N,3,3] (world-from-local, MuJoCo's xmat) and size [N,3]."""
  n = pos.shape[0]
  assert pos.shape == (n, 3) and mat.shape == (n, 3, 3) and size.shape == (n, 3), (
      pos.shape, mat.shape, size.shape)
  header = jnp.zeros((STRIDE,), jnp.float32)
  if origin is not None:
    header = header.at[:3].set(origin.astype(jnp.float32))
  body = jnp.concatenate([pos, mat.reshape(n, 9), size, jnp.zeros((n, STRIDE - 15), pos.dtype)], 1)
  return jnp.concatenate([header, body.astype(jnp.float32).reshape(-1)])


def _kernel(*refs, types, skip, shared_origin, strict_hi):
  """One block of rays against every primitive; see `nearest_hit`."""
  if shared_origin:
    dx, dy, dz, lo_ref, hi_ref, prm, t_out, i_out = refs
  else:
    ox, oy, oz, dx, dy, dz, lo_ref, hi_ref, prm, t_out, i_out = refs
  d = Vec3(dx[...], dy[...], dz[...])
  lo, hi = lo_ref[...], hi_ref[...]
  o = Vec3(prm[0], prm[1], prm[2]) if shared_origin else Vec3(ox[...], oy[...], oz[...])
  best_t = jnp.full(lo.shape, jnp.inf, jnp.float32)
  best_i = jnp.zeros(lo.shape, jnp.int32)
  for j, typ in enumerate(types):
    if typ in skip:
      continue
    base = _HEADER + j * STRIDE
    v = [prm[base + k] for k in range(15)]            # scalar loads: pos, rotation, size
    p, m, size = v[0:3], v[3:12], Vec3(*v[12:15])
    rel = [o.c[i] - p[i] for i in range(3)]
    # local frame = R^T (world - pos), R row-major: m[3 * row + col]
    o_loc = Vec3(*(rel[0] * m[i] + rel[1] * m[3 + i] + rel[2] * m[6 + i] for i in range(3)))
    d_loc = Vec3(*(d.c[0] * m[i] + d.c[1] * m[3 + i] + d.c[2] * m[6 + i] for i in range(3)))
    t = jnp.broadcast_to(intersect.HIT[typ](o_loc, d_loc, size), lo.shape)
    inside = (t >= lo) & ((t < hi) if strict_hi else (t <= hi))
    closer = inside & (t < best_t)
    best_t = jnp.where(closer, t, best_t)
    best_i = jnp.where(closer, j, best_i)
  t_out[...] = best_t
  i_out[...] = best_i


def nearest_hit(types: Sequence[int], prims, dirs, t_lo, t_hi, origins=None, *,
                skip: Sequence[int] = (), strict_hi: bool = False, block: int = 512,
                interpret=None):
  """(t [P] with +inf on a miss, index [P] int32, 0 on a miss) of each ray's nearest hit.

  types: static mjtGeom of each of the N packed primitives; prims: `pack(...)` (the shared origin
  in its header when origins is None); dirs [P,3] world directions; origins None or [P,3];
  a hit counts when t_lo <= t <= t_hi ([P] each; `strict_hi`: t < t_hi); primitives whose type is
  in `skip` are ignored. Equals `renderer.trace` (origins None) and, with skip=(PLANE,),
  strict_hi and t_lo = 0, `renderer.occluded` as `t < max_t`. block: rays per program (a power of
  two); P is padded up to a multiple of it. interpret: None = Pallas' interpreter unless on GPU.
  """
  types = tuple(int(t) for t in types)
  n_rays = dirs.shape[0]
  assert dirs.shape == (n_rays, 3), dirs.shape
  assert prims.shape == ((len(types) + 1) * STRIDE,), (prims.shape, len(types))
  assert block > 0 and block & (block - 1) == 0, f"block must be a power of two, got {block}"
  if interpret is None:
    interpret = jax.default_backend() != "gpu"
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
  prims = prims.astype(jnp.float32)
  prims = jnp.pad(prims, (0, (1 << (prims.shape[0] - 1).bit_length()) - prims.shape[0]))
  prm_spec = pl.BlockSpec(prims.shape, lambda i: (0,))
  params = None
  if not interpret:
    from jax.experimental.pallas import triton as pl_triton
    params = pl_triton.CompilerParams(num_warps=4, num_stages=1)
  kernel = lambda *refs: _kernel(*refs, types=types, skip=tuple(int(s) for s in skip),
                                 shared_origin=origins is None, strict_hi=strict_hi)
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
