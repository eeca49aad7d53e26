"""Colours of hit points: textures, MuJoCo-style lighting, shadows, sky.

The lighting follows MuJoCo's OpenGL fixed-function model (mjr_render): per light
ambient*rgb + att*spot*(diffuse*rgb*max(n.l, 0) + specular*mat_specular*max(n.h, 0)^(128 shininess)),
plus the headlight (a directional light along the view direction) and emission. A reflective
surface (DMC's floor, reflectance .2) shows (1 - reflectance) of its lit colour: MuJoCo blends
it over the mirrored scene, whose objects we do not draw (compared with MuJoCo's frames, also
mirroring the sky made the floor too bright). Shadows: one occlusion ray
per shadow-casting light (cost: one more pixels x objects pass per light). Lighting is per pixel,
where MuJoCo's is per vertex (Gouraud) on its plane grid, so spot falloff on planes with a coarse
grid (finger, reacher) looks smoother in MuJoCo.
"""

import jax
import jax.numpy as jnp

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


def shade(lights, data, attr, base, normal, point, view_dir, occluded_fn):
  """Lit colour [P,3] of hit points.

  attr: per-pixel attribute columns (scene.COLUMNS); base: [P,3] surface colour; normal: [P,3]
  unit world normal facing the camera; point: [P,3] world hit points; view_dir: [P,3] unit ray
  directions; occluded_fn(origins [P,3], dirs [P,3], max_t [P]) -> bool [P], or None: no shadows.
  """
  spec = attr["specular"]
  expo = 128.0 * attr["shininess"]
  emis = attr["emission"]
  to_eye = -view_dir
  # headlight: directional, shining along the view direction
  ndl = jnp.maximum(dot3(normal, to_eye), 0.0)[:, None]
  color = base * (emis + lights.head_ambient + lights.head_diffuse * ndl)
  color = color + lights.head_specular * spec * ndl ** expo
  if lights.mode.shape[0]:
    lpos, ldir = light_poses(lights, data)
    for k in range(lights.mode.shape[0]):  # few lights: a static loop
      if lights.directional[k]:
        to_l = jnp.broadcast_to(-ldir[k], point.shape)
        dist = jnp.full(point.shape[:1], jnp.inf)
        factor = jnp.ones(point.shape[:1] + (1,))
      else:
        d = lpos[k] - point
        dist = jnp.sqrt(dot3(d, d))
        to_l = d / jnp.maximum(dist, 1e-9)[:, None]
        cos_a = -dot3(to_l, ldir[k])
        spot = jnp.where(cos_a >= lights.cos_cutoff[k],
                         jnp.maximum(cos_a, 0.0) ** lights.exponent[k], 0.0)
        att = lights.attenuation[k]
        factor = (spot / (att[0] + att[1] * dist + att[2] * dist * dist))[:, None]
      ndl = jnp.maximum(dot3(normal, to_l), 0.0)[:, None]
      half = to_l + to_eye
      half = half / jnp.maximum(jnp.sqrt(dot3(half, half)), 1e-9)[:, None]
      ndh = jnp.maximum(dot3(normal, half), 0.0)[:, None]
      lit = factor * (lights.diffuse[k] * base * ndl + lights.specular[k] * spec * ndh ** expo)
      lit = jnp.where(ndl > 0.0, lit, 0.0)
      if occluded_fn is not None and lights.castshadow[k]:
        shadowed = occluded_fn(point + 1e-4 * normal, to_l, dist)
        lit = jnp.where(shadowed[:, None], 0.0, lit)
      color = color + lights.ambient[k] * base + lit
  return color * (1.0 - attr["reflectance"])
