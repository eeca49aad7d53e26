"""Conservative screen-space culling for the ray caster: which primitives can a tile's rays hit.

The image is cut into tiles of th x tw pixels. A primitive's bounding sphere (centre = its pose,
radius from its size) is tested against each tile's view pyramid (the four planes through the
camera spanned by the tile's extreme pixel-centre rays), and, for shadow rays, against a capsule
around all of the tile's shadow-ray segments. A primitive that fails the test cannot be hit by
any ray of the tile (up to a small safety margin for float error), so leaving it out changes no
result: `renderer.trace_culled` / `renderer.occluded_culled` intersect each tile's rays only with
its first K candidates per primitive type, in index order, and take more chunks of K when a tile
has more (a while loop: under vmap it runs as many chunks as the worst frame of the batch needs).
Everything here is cheap: [T, n] tests, T tiles, n primitives.
"""

import numpy as np
import jax
import jax.numpy as jnp

from mjx_infopower.render import intersect
from mjx_infopower.render.intersect import dot3

# absolute (m), relative to the radius and relative to the distance: covers float error of the
# rays and of the intersectors (1e-6 relative); costs a few false positives at silhouettes
_MARGIN_ABS, _MARGIN_REL, _MARGIN_DIST = 1e-3, 1e-3, 1e-5


def divisor_at_most(n: int, want: int) -> int:
  """Largest divisor of n that is <= want (tiles must tile the image exactly)."""
  return max(d for d in range(1, min(n, want) + 1) if n % d == 0)


def tile_planes(fovy_deg: float, height: int, width: int, th: int, tw: int) -> np.ndarray:
  """f32 [T, 4, 3] unit inward normals (camera frame) of each tile's pyramid of pixel-centre
  rays; tiles row-major, T = (height / th) * (width / tw). Uses `camera_rays`' pixel centres."""
  half_h = np.tan(np.deg2rad(fovy_deg) / 2.0)
  half_w = half_h * width / height
  x = (2.0 * (np.arange(width) + 0.5) / width - 1.0) * half_w      # ray (x, y, -1)
  y = (1.0 - 2.0 * (np.arange(height) + 0.5) / height) * half_h
  out = []
  for r in range(height // th):
    ys = y[r * th:(r + 1) * th]
    for c in range(width // tw):
      xs = x[c * tw:(c + 1) * tw]
      x0, x1, y0, y1 = xs.min(), xs.max(), ys.min(), ys.max()
      # p inside iff p.x >= -x0 p.z, p.x <= -x1 p.z, p.y >= -y0 p.z, p.y <= -y1 p.z
      n = np.array([[1, 0, x0], [-1, 0, -x1], [0, 1, y0], [0, -1, -y1]], np.float64)
      out.append(n / np.linalg.norm(n, axis=1, keepdims=True))
  return np.asarray(out, np.float32)


def to_tiles(x, height, width, th, tw):
  """[H*W, ...] row-major pixels -> [T, th*tw, ...] tiles (a transpose, no gather)."""
  rest = x.shape[1:]
  x = x.reshape((height // th, th, width // tw, tw) + rest)
  x = jnp.moveaxis(x, 2, 1)
  return x.reshape(((height // th) * (width // tw), th * tw) + rest)


def from_tiles(x, height, width, th, tw):
  """Inverse of `to_tiles`: [T, th*tw, ...] -> [H*W, ...]."""
  rest = x.shape[2:]
  x = x.reshape((height // th, width // tw, th, tw) + rest)
  x = jnp.moveaxis(x, 1, 2)
  return x.reshape((height * width,) + rest)


def bounding_radius(typ: int, size):
  """Radius [n] of a sphere around the primitive's origin containing it; size [n, 3]."""
  if typ == intersect.SPHERE:
    return size[:, 0]
  if typ == intersect.CAPSULE:
    return size[:, 0] + size[:, 1]
  if typ == intersect.CYLINDER:
    return jnp.sqrt(size[:, 0] ** 2 + size[:, 1] ** 2)
  if typ == intersect.ELLIPSOID:
    return jnp.max(size, axis=1)
  if typ == intersect.BOX:
    return jnp.sqrt(dot3(size, size))
  raise ValueError(f"cull: no bounding radius for type {intersect.NAMES.get(typ, typ)}")


def _padded(radius, dist):
  return radius * (1.0 + _MARGIN_REL) + _MARGIN_ABS + _MARGIN_DIST * dist


def view_mask(planes, cam_pos, cam_mat, centres, radius):
  """bool [T, n]: primitive spheres (world centres [n,3], radius [n]) meeting each tile's pyramid
  (planes [T,4,3], camera frame). Conservative: a sphere outside is outside one of the planes."""
  rel = centres - cam_pos
  c_cam = jnp.stack([dot3(rel, cam_mat[:, i]) for i in range(3)], -1)        # R^T (c - p), [n,3]
  r = _padded(radius, jnp.sqrt(dot3(c_cam, c_cam)))
  dist = jnp.einsum("tkj,nj->tkn", planes, c_cam, precision=jax.lax.Precision.HIGHEST)  # [T,4,n]
  return jnp.all(dist >= -r[None, None, :], axis=1)


def shadow_mask(origins, dirs, max_t, relevant, centres, radius):
  """bool [T, n]: primitive spheres that may meet a shadow ray of the tile (rays origins, unit
  dirs [T,S,3], lengths max_t [T,S], +inf allowed) among its `relevant` [T,S] pixels.

  The rays of a tile lie in a capsule around a segment from the mean origin m: to the mean end
  point when every length is finite (radius: the larger spread of origins and of end points),
  else along the first relevant ray's direction to infinity, with a radius growing with the
  spread of directions. A tile with no relevant pixel needs no primitive."""
  w = relevant.astype(origins.dtype)[..., None]
  count = jnp.maximum(jnp.sum(w, axis=1), 1.0)                               # [T, 1]
  m = jnp.sum(w * origins, axis=1) / count                                   # [T, 3]
  spread = lambda x, c: jnp.max(jnp.where(relevant, jnp.sqrt(dot3(x - c[:, None], x - c[:, None])),
                                          0.0), axis=1)
  rho_a = spread(origins, m)                                                 # [T]
  finite = jnp.all(jnp.isfinite(max_t) | ~relevant, axis=1)                  # [T]
  ends = origins + jnp.where(relevant & jnp.isfinite(max_t), max_t, 0.0)[..., None] * dirs
  far = jnp.sum(w * ends, axis=1) / count
  rho_seg = jnp.maximum(rho_a, spread(ends, far))
  first = jnp.argmax(relevant, axis=1)
  d0 = jnp.take_along_axis(dirs, first[:, None, None], axis=1)[:, 0]         # [T, 3]
  delta = spread(dirs, d0)
  # distance of each centre from the segment m -> far (finite) or the ray m + s d0, s >= 0
  rel = centres[None] - m[:, None]                                           # [T, n, 3]
  axis = jnp.where(finite[:, None], far - m, d0)                             # [T, 3]
  s = dot3(rel, axis[:, None]) / jnp.maximum(dot3(axis, axis), 1e-20)[:, None]
  s = jnp.where(finite[:, None], jnp.clip(s, 0.0, 1.0), jnp.maximum(s, 0.0))
  off = rel - s[..., None] * axis[:, None]
  dist = jnp.sqrt(dot3(off, off))                                            # [T, n]
  to_centre = jnp.sqrt(dot3(rel, rel))
  # a ray point within the sphere has s <= |c - m| + rho_a + r, so it strays <= that * delta
  rho = jnp.where(finite[:, None], rho_seg[:, None],
                  rho_a[:, None] + delta[:, None] * (to_centre + rho_a[:, None] + radius[None]))
  r = _padded(radius[None], to_centre)
  return (dist <= r + rho) & jnp.any(relevant, axis=1)[:, None]


def compact(mask, chunk, k: int):
  """Candidates of chunk `chunk` (traced int): indices [T, k] of the primitives ranked
  chunk*k .. chunk*k + k-1 among each tile's True entries of mask [T, n] (ascending index, so a
  first-min over them breaks ties as the unculled pass does), and whether each slot is used."""
  rank = jnp.cumsum(mask.astype(jnp.int32), axis=1) - 1                     # [T, n]
  want = chunk * k + jnp.arange(k, dtype=jnp.int32)                          # [k]
  sel = mask[:, :, None] & (rank[:, :, None] == want[None, None, :])         # [T, n, k]
  idx = jnp.sum(jnp.where(sel, jnp.arange(mask.shape[1], dtype=jnp.int32)[None, :, None], 0), 1)
  return idx, jnp.any(sel, axis=1)
