"""Static scene description read once from an `mujoco.MjModel`: what is drawn and how it looks.

Everything here is host-side NumPy, fixed per model: which geoms and sites MuJoCo shows by default
(groups 0-2, alpha > 0), sorted by primitive type so each intersector runs only on its own slice;
their sizes, colours (MuJoCo's rule: an explicit rgba wins, else the material's), specular terms and
2D textures (DMC's checker floor); lights and headlight; the skybox reduced to a colour per
elevation. Poses are read from `mjx.Data` at render time (see `renderer.py`).
"""

import dataclasses

import mujoco
import numpy as np

from mjx_infopower.render import intersect
from mjx_infopower.render import tendon as tendon_lib

_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], np.float32)
_VISIBLE_GROUPS = 3  # mjvOption's default geomgroup / sitegroup: groups 0, 1, 2 are shown
_SKY_BINS = 256


@dataclasses.dataclass(frozen=True, eq=False)  # holds arrays: hash and compare by identity
class Scene:
  """Static arrays of N drawn objects: n_rigid geoms and sites sorted by type, then the capsule
  segments of tendons (whose poses and sizes are computed per frame)."""
  source: np.ndarray      # int32 [N]: 0 geom, 1 site, 2 tendon segment
  src_id: np.ndarray      # int32 [N]: geom or site id
  seg_id: np.ndarray      # int32 [N]: segmentation label: geom id; ngeom + site id for sites;
                          #   ngeom + nsite + tendon id for tendons
  type: np.ndarray        # int32 [N]: mjtGeom
  size: np.ndarray        # f32 [N, 3]
  rgb: np.ndarray         # f32 [N, 3] effective colour
  specular: np.ndarray    # f32 [N]
  shininess: np.ndarray   # f32 [N] (GL exponent = 128 * shininess)
  emission: np.ndarray    # f32 [N]
  reflectance: np.ndarray  # f32 [N]
  tex_id: np.ndarray      # int32 [N]: index into `textures`, -1 for none
  texrepeat: np.ndarray   # f32 [N, 2]
  texuniform: np.ndarray  # bool [N]
  slices: tuple           # ((mjtGeom, start, stop), ...) contiguous runs of one type
  textures: np.ndarray    # f32 [K, TH, TW, 3] in [0, 1] (K >= 1; a dummy when none)
  tex_shape: np.ndarray   # int32 [K, 2]: (height, width) of each texture
  sky: np.ndarray         # f32 [_SKY_BINS, 3]: sky colour by elevation, -90..90 degrees
  floor_geom_ids: tuple   # plane geom ids
  ngeom: int
  n_rigid: int            # geoms + sites; objects [n_rigid:] are tendon segments
  tendons: tendon_lib.Tendons


@dataclasses.dataclass(frozen=True, eq=False)  # holds arrays: hash and compare by identity
class Lights:
  """Model lights (L of them) and the headlight; poses follow MuJoCo's mj_camlight."""
  index: np.ndarray       # int32 [L]: light id in the model (active lights only)
  mode: np.ndarray        # int32 [L]: mjtCamLight
  bodyid: np.ndarray      # int32 [L]
  targetbodyid: np.ndarray  # int32 [L]
  pos: np.ndarray         # f32 [L, 3] body-frame position
  dir: np.ndarray         # f32 [L, 3] body-frame direction
  pos0: np.ndarray        # f32 [L, 3] world offset for TRACK
  poscom0: np.ndarray     # f32 [L, 3] world offset for TRACKCOM
  dir0: np.ndarray        # f32 [L, 3] world direction for TRACK/TRACKCOM
  directional: np.ndarray  # bool [L]
  ambient: np.ndarray     # f32 [L, 3]
  diffuse: np.ndarray     # f32 [L, 3]
  specular: np.ndarray    # f32 [L, 3]
  cos_cutoff: np.ndarray  # f32 [L]
  exponent: np.ndarray    # f32 [L]
  attenuation: np.ndarray  # f32 [L, 3]
  castshadow: np.ndarray  # bool [L]
  head_ambient: np.ndarray  # f32 [3]
  head_diffuse: np.ndarray  # f32 [3]
  head_specular: np.ndarray  # f32 [3]


def _effective(rgba, matid, mat_rgba):
  """MuJoCo's colour rule: an rgba other than the default wins over the material's."""
  out = np.array(rgba, np.float32)
  if matid >= 0 and np.allclose(rgba, _DEFAULT_RGBA):
    out = np.array(mat_rgba[matid], np.float32)
  return out


def _sky_lut(m: mujoco.MjModel) -> np.ndarray:
  """Mean skybox colour per elevation bin (what MuJoCo's mipmapped sky looks like at 64x64).

  The cube texture stacks faces +X, -X, +Y, -Y, +Z, -Z; MuJoCo turns texture +Y to world up, and
  side faces have their top row up. Without a skybox the sky is black (MuJoCo's clear colour).
  """
  lut = np.zeros((_SKY_BINS, 3), np.float32)
  sky = [t for t in range(m.ntex) if m.tex_type[t] == mujoco.mjtTexture.mjTEXTURE_SKYBOX]
  if not sky:
    return lut
  t = sky[0]
  w, h, c = int(m.tex_width[t]), int(m.tex_height[t]), int(m.tex_nchannel[t])
  img = m.tex_data[m.tex_adr[t]:m.tex_adr[t] + w * h * c].reshape(h, w, c)[..., :3] / 255.0
  if h != 6 * w:  # a single-image skybox: treat it as an equirectangular-ish vertical gradient
    col = img.mean(axis=1)
    idx = np.linspace(h - 1, 0, _SKY_BINS).astype(int)
    return col[idx].astype(np.float32)
  faces = img.reshape(6, w, w, 3)
  elev = np.deg2rad(np.linspace(-90, 90, _SKY_BINS))
  az = np.linspace(0, 2 * np.pi, 1024, endpoint=False)
  e, a = np.meshgrid(elev, az, indexing="ij")
  x, y, z = np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)
  ax, az_ = np.abs(np.stack([x, y], -1)).max(-1), np.abs(z)
  top = az_ >= ax
  # side faces: column from the horizontal direction, row from height (row 0 = up)
  major = np.maximum(ax, 1e-9)
  row_side = np.clip(((1 - z / major) / 2 * w).astype(int), 0, w - 1)
  side_face = np.where(np.abs(x) >= np.abs(y), np.where(x > 0, 0, 1), np.where(y > 0, 4, 5))
  horiz = np.where(np.abs(x) >= np.abs(y), y / major, x / major)
  col_side = np.clip(((horiz + 1) / 2 * w).astype(int), 0, w - 1)
  zmaj = np.maximum(az_, 1e-9)
  row_top = np.clip(((y / zmaj + 1) / 2 * w).astype(int), 0, w - 1)
  col_top = np.clip(((x / zmaj + 1) / 2 * w).astype(int), 0, w - 1)
  face = np.where(top, np.where(z > 0, 2, 3), side_face)
  row = np.where(top, row_top, row_side)
  col = np.where(top, col_top, col_side)
  return faces[face, row, col].mean(axis=1).astype(np.float32)


def _textures(m, tex_ids):
  """Stack the used 2D textures into one zero-padded array."""
  if not tex_ids:
    return np.zeros((1, 1, 1, 3), np.float32), np.ones((1, 2), np.int32)
  shapes = [(int(m.tex_height[t]), int(m.tex_width[t])) for t in tex_ids]
  th, tw = max(s[0] for s in shapes), max(s[1] for s in shapes)
  out = np.zeros((len(tex_ids), th, tw, 3), np.float32)
  for k, t in enumerate(tex_ids):
    h, w = shapes[k]
    c = int(m.tex_nchannel[t])
    img = m.tex_data[m.tex_adr[t]:m.tex_adr[t] + h * w * c].reshape(h, w, c)
    out[k, :h, :w] = img[..., :3] / 255.0
  return out, np.array(shapes, np.int32)


def type_runs(types) -> list:
  """[(mjtGeom, start, stop), ...]: the maximal runs of one type in `types`, in order."""
  runs, start = [], 0
  for k in range(1, len(types) + 1):
    if k == len(types) or types[k] != types[start]:
      runs.append((int(types[start]), start, k))
      start = k
  return runs


def make_scene(m: mujoco.MjModel) -> Scene:
  """Collects the visible geoms and sites of `m` and their looks; raises on unsupported types."""
  rows = []  # (type, source, id, size, rgba, matid)
  for i in range(m.ngeom):
    rgba = _effective(m.geom_rgba[i], m.geom_matid[i], m.mat_rgba)
    if m.geom_group[i] < _VISIBLE_GROUPS and rgba[3] > 0:
      rows.append((int(m.geom_type[i]), 0, i, m.geom_size[i], rgba, int(m.geom_matid[i])))
  for i in range(m.nsite):
    rgba = _effective(m.site_rgba[i], m.site_matid[i], m.mat_rgba)
    if m.site_group[i] < _VISIBLE_GROUPS and rgba[3] > 0:
      rows.append((int(m.site_type[i]), 1, i, m.site_size[i], rgba, int(m.site_matid[i])))
  names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM if s == 0 else mujoco.mjtObj.mjOBJ_SITE, i)
           or f"{'geom' if s == 0 else 'site'} {i}" for _, s, i, *_ in rows]
  intersect.check_supported([r[0] for r in rows], names)
  order = sorted(range(len(rows)), key=lambda k: (intersect.SUPPORTED.index(rows[k][0]), k))
  rows = [rows[k] for k in order]
  n = len(rows)
  if n == 0:
    raise ValueError("render: the model has no visible geoms or sites (all hidden or alpha 0)")

  tex_ids, tex_of = [], []
  for typ, _, _, _, _, mat in rows:
    tid = int(m.mat_texid[mat, mujoco.mjtTextureRole.mjTEXROLE_RGB]) if mat >= 0 else -1
    if tid >= 0 and typ == intersect.PLANE and m.tex_type[tid] == mujoco.mjtTexture.mjTEXTURE_2D:
      if tid not in tex_ids:
        tex_ids.append(tid)
      tex_of.append(tex_ids.index(tid))
    else:
      tex_of.append(-1)  # textures on non-plane primitives are not sampled: flat colour
  textures, tex_shape = _textures(m, tex_ids)

  def mat_field(field, default):
    return np.array([getattr(m, field)[r[5]] if r[5] >= 0 else default for r in rows], np.float32)

  tendons = tendon_lib.make_tendons(m, _VISIBLE_GROUPS)
  n_ten = tendons.num_segments
  types = np.array([r[0] for r in rows] + [tendon_lib.TYPE] * n_ten, np.int32)
  slices = type_runs(types[:n])
  if n_ten:
    slices.append((tendon_lib.TYPE, n, n + n_ten))
  mats = [r[5] for r in rows]

  def per_object(values, tendon_value, dtype=np.float32):
    """Array over all N objects: values for geoms/sites, tendon_value repeated for tendons."""
    arr = np.asarray(values, dtype)
    pad = np.broadcast_to(np.asarray(tendon_value, dtype), (n_ten,) + arr.shape[1:])
    return np.concatenate([arr, pad]) if n_ten else arr

  def mat_field(field, default):
    return per_object([getattr(m, field)[k] if k >= 0 else default for k in mats], default)

  return Scene(
      source=per_object([r[1] for r in rows], 2, np.int32),
      src_id=per_object([r[2] for r in rows], -1, np.int32),
      seg_id=np.concatenate([np.array([r[2] if r[1] == 0 else m.ngeom + r[2] for r in rows],
                                      np.int32), tendons.seg_id]),
      type=types,
      size=per_object([r[3] for r in rows], 0.0),
      rgb=np.concatenate([np.array([r[4][:3] for r in rows], np.float32), tendons.rgb]),
      specular=mat_field("mat_specular", 0.5),
      shininess=mat_field("mat_shininess", 0.5),
      emission=mat_field("mat_emission", 0.0),
      reflectance=mat_field("mat_reflectance", 0.0),
      tex_id=per_object(tex_of, -1, np.int32),
      texrepeat=per_object([m.mat_texrepeat[k] if k >= 0 else (1.0, 1.0) for k in mats], 1.0),
      texuniform=per_object([bool(m.mat_texuniform[k]) if k >= 0 else False for k in mats],
                            False, bool),
      slices=tuple(slices),
      textures=textures,
      tex_shape=tex_shape,
      sky=_sky_lut(m),
      floor_geom_ids=tuple(int(i) for i in range(m.ngeom) if m.geom_type[i] == intersect.PLANE),
      ngeom=int(m.ngeom),
      n_rigid=n,
      tendons=tendons,
  )


# Columns of `attribute_table`: per-object looks gathered once per pixel.
COLUMNS = {"rgb": slice(0, 3), "specular": slice(3, 4), "shininess": slice(4, 5),
           "emission": slice(5, 6), "reflectance": slice(6, 7), "tex_id": slice(7, 8),
           "texrepeat": slice(8, 10), "texuniform": slice(10, 11), "tex_hw": slice(11, 13),
           "seg_id": slice(13, 14), "type": slice(14, 15), "tex_mean": slice(15, 18)}


def attribute_table(sc: Scene) -> np.ndarray:
  """f32 [N, 18]: every static per-object attribute in one table (ids are exact in float32), so
  a pixel's looks cost one row gather instead of one gather per attribute."""
  tex = np.maximum(sc.tex_id, 0)
  means = sc.textures.mean(axis=(1, 2))[tex] * (sc.tex_id >= 0)[:, None]
  cols = [sc.rgb, sc.specular[:, None], sc.shininess[:, None], sc.emission[:, None],
          sc.reflectance[:, None], sc.tex_id[:, None], sc.texrepeat, sc.texuniform[:, None],
          sc.tex_shape[tex], sc.seg_id[:, None], sc.type[:, None], means]
  table = np.concatenate([np.asarray(c, np.float32).reshape(len(sc.type), -1) for c in cols], 1)
  assert table.shape == (len(sc.type), 18), table.shape
  assert np.abs(sc.seg_id).max(initial=0) < 2 ** 24
  return table


def make_lights(m: mujoco.MjModel) -> Lights:
  """Reads the active model lights and the headlight."""
  act = np.nonzero(np.asarray(m.light_active, bool))[0] if m.nlight else np.zeros(0, int)
  f32 = lambda x: np.asarray(x, np.float32)[act] if m.nlight else np.zeros((0,), np.float32)
  head = m.vis.headlight
  on = float(bool(head.active))
  return Lights(
      index=np.asarray(act, np.int32),
      mode=np.asarray(m.light_mode, np.int32)[act],
      bodyid=np.asarray(m.light_bodyid, np.int32)[act],
      targetbodyid=np.asarray(m.light_targetbodyid, np.int32)[act],
      pos=f32(m.light_pos).reshape(-1, 3), dir=f32(m.light_dir).reshape(-1, 3),
      pos0=f32(m.light_pos0).reshape(-1, 3), poscom0=f32(m.light_poscom0).reshape(-1, 3),
      dir0=f32(m.light_dir0).reshape(-1, 3),
      directional=np.asarray(m.light_type, np.int32)[act] == mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
      ambient=f32(m.light_ambient).reshape(-1, 3), diffuse=f32(m.light_diffuse).reshape(-1, 3),
      specular=f32(m.light_specular).reshape(-1, 3),
      cos_cutoff=np.cos(np.deg2rad(f32(m.light_cutoff))), exponent=f32(m.light_exponent),
      attenuation=f32(m.light_attenuation).reshape(-1, 3),
      castshadow=np.asarray(m.light_castshadow, bool)[act],
      head_ambient=on * np.asarray(head.ambient, np.float32),
      head_diffuse=on * np.asarray(head.diffuse, np.float32),
      head_specular=on * np.asarray(head.specular, np.float32),
  )
