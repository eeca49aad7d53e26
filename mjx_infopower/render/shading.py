"""Colours of hit points: textures, MuJoCo-style lighting, shadows, sky.

The lighting follows MuJoCo's OpenGL fixed-function model (mjr_render): per light
ambient*rgb + att*spot*(diffuse*rgb*max(n.l, 0) + specular*mat_specular*max(n.h, 0)^(128 shininess)),
plus the headlight (a directional light along the camera's forward axis, the same vector for
every pixel) and emission. Lighting is per pixel, except on coarse finite planes under a spot
light: MuJoCo lights planes per vertex (Gouraud) on their `size[2]` grid, so there the light is
interpolated from the pixel's grid cell corners (reacher's one-cell floor is where this shows;
see VERTEX_LIT_MAX_CELLS for why finer grids stay per pixel). A reflective surface (DMC's
floor, reflectance .2) is drawn at full strength: MuJoCo blends the mirrored scene over it, and
we do not draw the mirrored bodies. Shadows: one occlusion ray per shadow-casting light (cost:
one more pixels x objects pass per light), per pixel.
"""

import jax
import jax.numpy as jnp
import numpy as np

from mjx_infopower.render import intersect
from mjx_infopower.render import scene as scene_lib
from mjx_infopower.render.intersect import dot3


def light_poses(lights: scene_lib.Lights, data):
  """World positions and unit directions of the model lights, as mj_camlight computes them.

  mjx.Data (3.17) carries no light_xpos/light_xdir, so they are derived from xpos, xmat and
  subtree_com; a Data that has them (newer MJX) is used directly.
  """
  if hasattr(data, "light_xpos") and hasattr(data, "light_xdir"):
    return data.light_xpos[lights.index], data.light_xdir[lights.index]
  bpos = data.xpos[lights.bodyid]                                          # [L, 3]
  bmat = data.xmat[lights.bodyid].reshape(-1, 3, 3)                        # [L, 3, 3]
  fixed_pos = bpos + jnp.einsum("lij,lj->li", bmat, lights.pos, precision=jax.lax.Precision.HIGHEST)
  fixed_dir = jnp.einsum("lij,lj->li", bmat, lights.dir, precision=jax.lax.Precision.HIGHEST)
  track_pos = bpos + lights.pos0
  com_pos = data.subtree_com[lights.bodyid] + lights.poscom0
  target = data.xpos[jnp.maximum(lights.targetbodyid, 0)]
  target_com = data.subtree_com[jnp.maximum(lights.targetbodyid, 0)]
  mode = lights.mode[:, None]
  pos = jnp.where(mode == 1, track_pos, jnp.where(mode == 2, com_pos, fixed_pos))
  dir_ = jnp.where((mode == 1) | (mode == 2), lights.dir0, fixed_dir)
  has_target = (lights.targetbodyid >= 0)[:, None]
  dir_ = jnp.where((mode == 3) & has_target, target - pos, dir_)
  dir_ = jnp.where((mode == 4) & has_target, target_com - pos, dir_)
  dir_ = dir_ / jnp.maximum(jnp.linalg.norm(dir_, axis=-1, keepdims=True), 1e-9)
  return pos, dir_


def plane_texture(sc: scene_lib.Scene, attr, p_local, footprint, size):
  """Samples each pixel's plane texture at local point p_local [P,3], repeating, with a cheap
  mipmap stand-in: the nearest texel is blended toward the texture's mean colour as the pixel's
  footprint on the plane (metres, [P]) covers more texels. attr: per-pixel attribute columns
  (scene.COLUMNS); size [P,3] plane sizes.

  Mapping measured against MuJoCo's renderer: the texture starts at the plane's (-x, +y) corner;
  with texuniform one repeat spans 2 / texrepeat metres, else the plane is covered texrepeat times.
  """
  rep = attr["texrepeat"]
  uniform = attr["texuniform"] > 0.5
  tex = jnp.maximum(attr["tex_id"][:, 0], 0).astype(jnp.int32)
  th, tw = attr["tex_hw"][:, 0], attr["tex_hw"][:, 1]
  extent = jnp.where(uniform, 2.0, 2.0 * jnp.maximum(size[:, :2], 1e-6))  # metres per repeat
  u = (p_local[:, 0] + size[:, 0]) * rep[:, 0] / extent[:, 0]
  v = (size[:, 1] - p_local[:, 1]) * rep[:, 1] / extent[:, 1]
  col = jnp.clip(((u - jnp.floor(u)) * tw).astype(jnp.int32), 0, tw.astype(jnp.int32) - 1)
  row = jnp.clip(((v - jnp.floor(v)) * th).astype(jnp.int32), 0, th.astype(jnp.int32) - 1)
  texel = jnp.asarray(sc.textures)[tex, row, col]
  texels_per_px = footprint * jnp.maximum(rep[:, 0] / extent[:, 0], rep[:, 1] / extent[:, 1]) * tw
  blend = jnp.clip(jnp.log2(jnp.maximum(texels_per_px, 1.0)) / jnp.log2(tw / 2.0), 0.0, 1.0)
  return texel * (1.0 - blend[:, None]) + attr["tex_mean"] * blend[:, None]


def sky(sc: scene_lib.Scene, dirs):
  """Sky colour of unit world ray directions [P,3], linear in elevation bins of the skybox LUT."""
  lut = jnp.asarray(sc.sky)
  n = lut.shape[0]
  elev = jnp.arcsin(jnp.clip(dirs[:, 2], -1.0, 1.0))
  x = (elev / jnp.pi + 0.5) * (n - 1)
  i0 = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, n - 2)
  w = (x - i0)[:, None]
  return lut[i0] * (1.0 - w) + lut[i0 + 1] * w


def spot_power(cos_a, exponent):
  """cos_a ** exponent: by repeated products (lax.integer_pow) for a whole exponent (MuJoCo's
  default spot exponent is 10), else pow. The kernel computes it the same way."""
  e = float(exponent)
  return cos_a ** int(e) if e.is_integer() and 0 <= e <= 128 else cos_a ** e


# Planes whose rendering grid has at most this many cells per side are lit per vertex under spot
# lights, as MuJoCo lights them (reacher's one-cell floor; finger's and ball_in_cup's are one cell
# too, but their only light is directional, the same at every vertex). Finer grids (every
# other task's floor: 40-2,500 cells of 0.2-0.5 m) are lit per pixel, which per-vertex lighting on
# them approaches (their floors moved by <= 0.1 of 255 with it, docs/PERF_NOTES.md) at no cost.
VERTEX_LIT_MAX_CELLS = 8


def grid_cells(half, spacing):
  """Cells per side of a plane's rendering grid (half-size, spacing; arrays or floats)."""
  return jnp.maximum(jnp.ceil(2.0 * half / jnp.maximum(spacing, 1e-6)), 1.0)


def grid_cell(coord, half, spacing):
  """The grid cell of a plane-local coordinate along one axis of a plane's rendering grid:
  (cells per side, the cell's low edge, its width, the coordinate's fraction across it in [0, 1]).
  Elementwise jnp, so the fused kernel uses it on its per-pixel values too."""
  half = jnp.maximum(half, 1e-6)
  cells = grid_cells(half, spacing)
  width = 2.0 * half / cells
  u = (coord + half) / width
  j = jnp.clip(jnp.floor(u), 0.0, cells - 1.0)
  return cells, -half + j * width, width, jnp.clip(u - j, 0.0, 1.0)


def vertex_lit(sc: scene_lib.Scene, lights: scene_lib.Lights) -> bool:
  """Static: does any plane of the scene get per-vertex light (a coarse finite plane, and a light
  that is not directional, the only kind whose light varies over a plane)?"""
  size = np.asarray(sc.size, np.float64)
  planes = (np.asarray(sc.type) == intersect.PLANE) & (size[:, :3] > 0).all(axis=1)
  cells = np.asarray(grid_cells(size[:, :2], size[:, 2:3]))
  coarse = planes & (cells <= VERTEX_LIT_MAX_CELLS).all(axis=1)
  return bool(coarse.any()) and not bool(np.all(lights.directional))


def plane_vertices(p_local, pos, mat, size, is_plane):
  """MuJoCo's plane grid around each pixel, for per-vertex (Gouraud) lighting of planes.

  MuJoCo draws a finite plane as a grid of quads `size[2]` apart and lights it at their corners.
  Returns (corners [4,P,3] world points of the pixel's grid cell, weights [4,P] bilinear, summing
  to 1, plane [P] bool: a finite plane of at most VERTEX_LIT_MAX_CELLS cells per side). p_local
  [P,3] plane-local hit points; pos [P,3], mat [P,3,3], size [P,3] the hit primitive's pose and
  size; is_plane [P] bool.
  """
  lit = is_plane & (size[:, 0] > 0) & (size[:, 1] > 0) & (size[:, 2] > 0)
  lo, frac = [], []
  for i in range(2):
    cells, low, width, f = grid_cell(p_local[:, i], size[:, i], size[:, 2])
    lit = lit & (cells <= VERTEX_LIT_MAX_CELLS)
    lo.append((low, width))
    frac.append(f)
  corners, weights = [], []
  for cx, cy in ((0, 0), (1, 0), (0, 1), (1, 1)):
    local = jnp.stack([lo[0][0] + cx * lo[0][1], lo[1][0] + cy * lo[1][1],
                       jnp.zeros_like(p_local[:, 0])], axis=1)
    corners.append(pos + jnp.einsum("pij,pj->pi", mat, local, precision=jax.lax.Precision.HIGHEST))
    weights.append((frac[0] if cx else 1.0 - frac[0]) * (frac[1] if cy else 1.0 - frac[1]))
  return jnp.stack(corners), jnp.stack(weights), lit


def shade(lights, data, attr, base, normal, point, view_dir, cam_pos, head_dir, occluded_fn,
          vertices=None):
  """Lit colour [P,3] of hit points.

  attr: per-pixel attribute columns (scene.COLUMNS); base: [P,3] surface colour; normal: [P,3]
  unit world normal facing the camera; point: [P,3] world hit points; view_dir: [P,3] unit ray
  directions; cam_pos [3] the camera's position and head_dir [3] its +z axis (towards the
  headlight), in world coordinates; occluded_fn(origins [P,3], dirs [P,3], max_t [P]) -> bool [P],
  or None: no shadows; vertices: `plane_vertices`' output, or None: every pixel lit per pixel.
  """
  spec = attr["specular"]
  expo = 128.0 * attr["shininess"]
  emis = attr["emission"]
  to_eye = -view_dir

  def unit(v):
    return v / jnp.maximum(jnp.sqrt(dot3(v, v)), 1e-9)[..., None]

  def highlight(to_l, eye):   # max(n.h, 0)^expo, zero where the light is behind the surface
    ndh = jnp.maximum(dot3(normal, unit(to_l + eye)), 0.0)
    return jnp.where(dot3(normal, to_l) > 0.0, ndh ** expo[:, 0], 0.0)

  # headlight: directional, along the camera's forward axis (one vector for every pixel, as
  # MuJoCo's light 0 in eye coordinates); the highlight's half vector takes the eye vector
  to_head = jnp.broadcast_to(head_dir, point.shape)
  ndl = jnp.maximum(dot3(normal, to_head), 0.0)[:, None]
  color = base * (emis + lights.head_ambient + lights.head_diffuse * ndl)
  color = color + lights.head_specular * spec * highlight(to_head, to_eye)[:, None]
  if lights.mode.shape[0]:
    lpos, ldir = light_poses(lights, data)
    for k in range(lights.mode.shape[0]):  # few lights: a static loop

      def intensity(pt, eye, k=k):
        """(to_l, dist, diffuse n.l * falloff, specular highlight * falloff) of light k at pt."""
        if lights.directional[k]:
          to_l = jnp.broadcast_to(-ldir[k], pt.shape)
          dist = jnp.full(pt.shape[:-1], jnp.inf)
          factor = jnp.ones(pt.shape[:-1])
        else:
          d = lpos[k] - pt
          dist = jnp.sqrt(dot3(d, d))
          to_l = d / jnp.maximum(dist, 1e-9)[..., None]
          cos_a = -dot3(to_l, ldir[k])
          spot = jnp.where(cos_a >= lights.cos_cutoff[k],
                           spot_power(jnp.maximum(cos_a, 0.0), lights.exponent[k]), 0.0)
          att = lights.attenuation[k]
          factor = spot / (att[0] + att[1] * dist + att[2] * dist * dist)
        return (to_l, dist, factor * jnp.maximum(dot3(normal, to_l), 0.0),
                factor * highlight(to_l, eye))

      to_l, dist, diff, hl = intensity(point, to_eye)
      if vertices is not None and not lights.directional[k]:
        # planes: lit at their grid's corners, interpolated (a directional light is skipped: its
        # n.l is the same at every corner, and the pixel's own highlight stands in for theirs)
        corners, weights, plane = vertices
        _, _, v_diff, v_hl = intensity(corners, unit(cam_pos - corners))
        diff = jnp.where(plane, (weights * v_diff).sum(0), diff)
        hl = jnp.where(plane, (weights * v_hl).sum(0), hl)
      lit = lights.diffuse[k] * base * diff[:, None] + lights.specular[k] * spec * hl[:, None]
      if occluded_fn is not None and lights.castshadow[k]:
        shadowed = occluded_fn(point + 1e-4 * normal, to_l, dist)
        lit = jnp.where(shadowed[:, None], 0.0, lit)
      color = color + lights.ambient[k] * base + lit
  return color
