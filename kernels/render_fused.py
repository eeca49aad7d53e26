"""Pallas kernel: a whole frame in one pass per block of pixels (primary rays, the hit's surface,
textures, lights, shadow rays, sky), writing only the pixel's colour and segmentation label.

Why: on an H100 the XLA renderer costs ~2 us per 64x64 frame, about 16 ms per 8192 walker frames
without shadows, for a scene of 8 primitives; fusing only the ray passes (kernels/raytrace.py)
bought 1.43x with shadows and nothing without (sixth session, BENCHMARKS.md): the time is in the
per-pixel shading chain that XLA runs as separate memory-bound fusions (gathers of the hit's pose
and looks, normals, texture, lights). Here every per-pixel value stays in registers; memory
traffic is the 16 bytes per pixel of output plus the camera rays (read once, shared by all frames).

The reference it must equal is `mjx_infopower.render.renderer.make_renderer(impl="xla")`; the
formulas follow `render/shading.py` (lighting, `plane_texture`, `sky`) and `render/intersect.py`
(`HIT`, evaluated on lanes through `raytrace.Vec3`; the normals are written out here per component,
since `intersect.NORMAL` builds [..., 3] arrays, which Triton blocks cannot hold).
tests/test_kernels.py compares whole frames with the XLA renderer and checks lowering to Triton.

Static per model (baked into the kernel as constants): primitive types, lights' colours, cones and
attenuation, which lights cast shadows. Per frame (one small packed array each): primitive poses
(`raytrace.pack`, with the camera pose in its header and the tendon-limit flag per primitive),
light positions and directions. Shared by all frames (unbatched under vmap): camera-frame rays and
clip distances, the attribute table (`scene.attribute_table`), textures, sky. Float32 only.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import pallas as pl

from kernels import raytrace
from kernels.raytrace import Vec3
from mjx_infopower.render import intersect
from mjx_infopower.render import scene as scene_lib
from mjx_infopower.render import shading

_NCOL = 18  # scene.attribute_table's columns
_COL = {k: sl.start for k, sl in scene_lib.COLUMNS.items()}


def _unit(x, y, z):
  inv = 1.0 / jnp.maximum(jnp.sqrt(x * x + y * y + z * z), 1e-12)
  return x * inv, y * inv, z * inv


def _normal(typ, p: Vec3, size: Vec3):
  """Outward unit normal (3 lane arrays) of a primitive of type typ at local point p
  (`intersect.NORMAL` per component)."""
  px, py, pz = p.c
  if typ == intersect.PLANE:
    zero = jnp.zeros_like(px)
    return zero, zero, zero + 1.0
  if typ == intersect.SPHERE:
    return _unit(px, py, pz)
  if typ == intersect.ELLIPSOID:
    s = size.c
    return _unit(px / (s[0] * s[0]), py / (s[1] * s[1]), pz / (s[2] * s[2]))
  if typ == intersect.CAPSULE:
    h = size.c[1]
    return _unit(px, py, pz - jnp.clip(pz, -h, h))
  if typ == intersect.CYLINDER:
    r, h = size.c[0], size.c[1]
    rho = jnp.sqrt(px * px + py * py)
    cap = jnp.abs(jnp.abs(pz) - h) < jnp.abs(rho - r)
    sx, sy, _ = _unit(px, py, jnp.zeros_like(px))
    zero = jnp.zeros_like(px)
    return jnp.where(cap, zero, sx), jnp.where(cap, zero, sy), jnp.where(cap, jnp.sign(pz), zero)
  if typ == intersect.BOX:
    q = [jnp.abs(p.c[i]) / size.c[i] for i in range(3)]
    ax0 = (q[0] >= q[1]) & (q[0] >= q[2])              # argmax: the first maximum
    ax1 = jnp.logical_not(ax0) & (q[1] >= q[2])
    ax2 = jnp.logical_not(ax0 | ax1)
    return tuple(jnp.where(ax, jnp.sign(p.c[i]), 0.0) for i, ax in enumerate((ax0, ax1, ax2)))
  raise ValueError(f"no normal for primitive type {typ}")


@dataclasses.dataclass(frozen=True, eq=False)
class Static:
  """What the kernel bakes in or reads unbatched; built once per renderer by `make_static`."""
  types: tuple            # mjtGeom of each packed primitive
  lights: scene_lib.Lights
  shadows: bool
  pixel_angle: float
  textured: bool          # any object has a texture
  tex_hw: tuple           # (TH, TW) of the padded texture array
  sky_bins: int
  limit_rgb: tuple        # tendon-at-limit colour, or None without tendons
  vertex_lit: bool        # shading.vertex_lit: some plane is lit at its grid's vertices
  rays: tuple             # 5 np.float32 [P]: camera-frame ray x, y, z, t_lo, t_hi
  table: np.ndarray       # f32 [N * 18] attribute table, flattened
  textures: np.ndarray    # f32 [K * TH * TW * 3]
  sky: np.ndarray         # f32 [bins * 3]


def make_static(sc: scene_lib.Scene, lights: scene_lib.Lights, rays_cam, t_lo, t_hi, *,
                shadows: bool, pixel_angle: float) -> Static:
  _, th, tw, _ = sc.textures.shape
  return Static(
      types=tuple(int(t) for t in sc.type), lights=lights, shadows=bool(shadows),
      pixel_angle=float(pixel_angle), textured=bool(np.any(sc.tex_id >= 0)), tex_hw=(th, tw),
      sky_bins=int(sc.sky.shape[0]),
      limit_rgb=(tuple(float(c) for c in sc.tendons.limit_rgb) if sc.tendons.num_segments
                 else None),
      vertex_lit=shading.vertex_lit(sc, lights),
      rays=tuple(np.asarray(a, np.float32) for a in (rays_cam[:, 0], rays_cam[:, 1],
                                                     rays_cam[:, 2], t_lo, t_hi)),
      table=np.asarray(scene_lib.attribute_table(sc), np.float32).reshape(-1),
      textures=np.asarray(sc.textures, np.float32).reshape(-1),
      sky=np.asarray(sc.sky, np.float32).reshape(-1))


def _kernel(rx, ry, rz, lo_ref, hi_ref, prm, lgt, tab, tex, sky_ref, r_out, g_out, b_out, s_out,
            *, st: Static, unroll: bool):
  types, L = st.types, st.lights
  # world ray directions: the camera's rotation (header [3:12], row-major) times the camera rays
  rc = (rx[...], ry[...], rz[...])
  cm = [prm[3 + k] for k in range(9)]
  d = Vec3(*(cm[3 * i] * rc[0] + cm[3 * i + 1] * rc[1] + cm[3 * i + 2] * rc[2] for i in range(3)))
  o = Vec3(prm[0], prm[1], prm[2])

  def keep_surface(carry, closer, typ, t, o_loc, d_loc, size, m):
    """The nearest primitive's local hit point and world normal, alongside best_t."""
    p_loc = Vec3(*(o_loc.c[i] + t * d_loc.c[i] for i in range(3)))
    n = _normal(typ, p_loc, size)
    n_w = tuple(m[3 * i] * n[0] + m[3 * i + 1] * n[1] + m[3 * i + 2] * n[2] for i in range(3))
    new = p_loc.c + n_w
    return tuple(jnp.where(closer, a, b) for a, b in zip(new, carry))

  zero = jnp.zeros_like(rc[0])
  t_hit, obj, surf = raytrace.nearest_loop(prm, types, o, d, lo_ref[...], hi_ref[...],
                                           visit=keep_surface, carry=(zero,) * 6, unroll=unroll)
  hit = t_hit < jnp.inf
  t_hit = jnp.where(hit, t_hit, 0.0)
  p_loc = Vec3(*surf[:3])
  normal = Vec3(*surf[3:])
  n_dot_d = intersect.dot3(normal, d)
  flip = jnp.where(n_dot_d > 0.0, -1.0, 1.0)
  normal = Vec3(*(flip * c for c in normal.c))
  point = Vec3(*(o.c[i] + t_hit * d.c[i] for i in range(3)))

  col = lambda name, k=0: tab[obj * _NCOL + (_COL[name] + k)]     # the hit object's looks
  base = [col("rgb", k) for k in range(3)]
  if st.limit_rgb is not None:   # a tendon at its length limit takes MuJoCo's constraint colour
    limit = prm[raytrace._HEADER + obj * raytrace.STRIDE + 15] > 0.5
    base = [jnp.where(limit, st.limit_rgb[k], base[k]) for k in range(3)]
  if st.textured:   # shading.plane_texture
    tex_id = col("tex_id")
    textured = tex_id >= 0.0
    size = [prm[raytrace._HEADER + obj * raytrace.STRIDE + 12 + k] for k in range(2)]
    footprint = t_hit * st.pixel_angle / jnp.maximum(jnp.abs(n_dot_d), 0.05)
    uniform = col("texuniform") > 0.5
    rep = [col("texrepeat", k) for k in range(2)]
    th, tw = col("tex_hw", 0), col("tex_hw", 1)
    ext = [jnp.where(uniform, 2.0, 2.0 * jnp.maximum(size[k], 1e-6)) for k in range(2)]
    u = (p_loc.c[0] + size[0]) * rep[0] / ext[0]
    v = (size[1] - p_loc.c[1]) * rep[1] / ext[1]
    cidx = jnp.clip(((u - jnp.floor(u)) * tw).astype(jnp.int32), 0, tw.astype(jnp.int32) - 1)
    ridx = jnp.clip(((v - jnp.floor(v)) * th).astype(jnp.int32), 0, th.astype(jnp.int32) - 1)
    tex_k = jnp.maximum(tex_id, 0.0).astype(jnp.int32)
    texel_at = ((tex_k * st.tex_hw[0] + ridx) * st.tex_hw[1] + cidx) * 3
    per_px = footprint * jnp.maximum(rep[0] / ext[0], rep[1] / ext[1]) * tw
    blend = jnp.clip(jnp.log2(jnp.maximum(per_px, 1.0)) / jnp.log2(tw / 2.0), 0.0, 1.0)
    for k in range(3):
      texel = tex[texel_at + k] * (1.0 - blend) + col("tex_mean", k) * blend
      base[k] = jnp.where(textured, base[k] * texel, base[k])

  # shading.plane_vertices: a coarse finite plane is lit at its grid cell's corners, interpolated
  if st.vertex_lit:
    pbase = raytrace._HEADER + obj * raytrace.STRIDE
    ppos = [prm[pbase + k] for k in range(3)]
    pm = [prm[pbase + 3 + k] for k in range(9)]
    psz = [prm[pbase + 12 + k] for k in range(3)]
    plane = ((col("type") == float(intersect.PLANE)) & (psz[0] > 0.0) & (psz[1] > 0.0)
             & (psz[2] > 0.0))
    cell_lo, cell_w, frac = [], [], []
    for i in range(2):
      cells, low, width, f = shading.grid_cell(p_loc.c[i], psz[i], psz[2])
      plane = plane & (cells <= shading.VERTEX_LIT_MAX_CELLS)
      cell_lo.append(low)
      cell_w.append(width)
      frac.append(f)
    corners, weights = [], []
    for cx, cy in ((0, 0), (1, 0), (0, 1), (1, 1)):
      lx, ly = cell_lo[0] + cx * cell_w[0], cell_lo[1] + cy * cell_w[1]
      corners.append(Vec3(*(ppos[i] + pm[3 * i] * lx + pm[3 * i + 1] * ly for i in range(3))))
      weights.append((frac[0] if cx else 1.0 - frac[0]) * (frac[1] if cy else 1.0 - frac[1]))

  # shading.shade: headlight, then each model light (static loop), shadows by occlusion rays
  spec, expo, emis = col("specular"), 128.0 * col("shininess"), col("emission")
  to_eye = Vec3(*(-c for c in d.c))

  def unit(v):
    inv = 1.0 / jnp.maximum(jnp.sqrt(v.c[0] * v.c[0] + v.c[1] * v.c[1] + v.c[2] * v.c[2]), 1e-9)
    return Vec3(*(c * inv for c in v.c))

  def highlight(to_l, eye):   # max(n.h, 0)^expo, zero where the light is behind the surface
    h = unit(Vec3(*(to_l.c[i] + eye.c[i] for i in range(3))))
    ndh = jnp.maximum(intersect.dot3(normal, h), 0.0)
    return jnp.where(intersect.dot3(normal, to_l) > 0.0, ndh ** expo, 0.0)

  # the headlight shines along the camera's forward axis: its +z column, cm[2], cm[5], cm[8]
  to_head = Vec3(zero + cm[2], zero + cm[5], zero + cm[8])
  ndl = jnp.maximum(intersect.dot3(normal, to_head), 0.0)
  head_spec = spec * highlight(to_head, to_eye)
  color = [base[k] * (emis + float(L.head_ambient[k]) + float(L.head_diffuse[k]) * ndl)
           + float(L.head_specular[k]) * head_spec for k in range(3)]
  for k in range(L.mode.shape[0]):
    lpos = [lgt[6 * k + i] for i in range(3)]
    ldir = [lgt[6 * k + 3 + i] for i in range(3)]

    def intensity(pt, eye, k=k, lpos=lpos, ldir=ldir):
      """(to_l, dist, diffuse n.l * falloff, highlight * falloff) of light k at points pt."""
      if L.directional[k]:
        to_l = Vec3(*(zero - c for c in ldir))
        dist, factor = zero + jnp.inf, zero + 1.0
      else:
        dl = [lpos[i] - pt.c[i] for i in range(3)]
        dist = jnp.sqrt(dl[0] * dl[0] + dl[1] * dl[1] + dl[2] * dl[2])
        inv = 1.0 / jnp.maximum(dist, 1e-9)
        to_l = Vec3(*(c * inv for c in dl))
        cos_a = -(to_l.c[0] * ldir[0] + to_l.c[1] * ldir[1] + to_l.c[2] * ldir[2])
        spot = jnp.where(cos_a >= float(L.cos_cutoff[k]),
                         shading.spot_power(jnp.maximum(cos_a, 0.0), L.exponent[k]), 0.0)
        att = [float(a) for a in L.attenuation[k]]
        factor = spot / (att[0] + att[1] * dist + att[2] * dist * dist)
      return (to_l, dist, factor * jnp.maximum(intersect.dot3(normal, to_l), 0.0),
              factor * highlight(to_l, eye))

    to_l, dist, diff, hl = intensity(point, to_eye)
    if st.vertex_lit and not L.directional[k]:   # a coarse plane's light: from its corners
      v_diff, v_hl = zero, zero
      for c_pt, w in zip(corners, weights):
        _, _, cd, ch = intensity(c_pt, unit(Vec3(*(o.c[i] - c_pt.c[i] for i in range(3)))))
        v_diff, v_hl = v_diff + w * cd, v_hl + w * ch
      diff, hl = jnp.where(plane, v_diff, diff), jnp.where(plane, v_hl, hl)
    spec_k = spec * hl
    shadowed = None
    if st.shadows and L.castshadow[k]:
      origin = Vec3(*(point.c[i] + 1e-4 * normal.c[i] for i in range(3)))
      t_occ, _, _ = raytrace.nearest_loop(prm, types, origin, to_l, zero, dist,
                                          skip=(intersect.PLANE,), strict_hi=True,
                                          unroll=unroll)
      shadowed = t_occ < dist
    for c in range(3):
      lit = float(L.diffuse[k][c]) * base[c] * diff + float(L.specular[k][c]) * spec_k
      if shadowed is not None:
        lit = jnp.where(shadowed, 0.0, lit)
      color[c] = color[c] + float(L.ambient[k][c]) * base[c] + lit

  # shading.sky for the misses
  elev = jnp.arcsin(jnp.clip(d.c[2], -1.0, 1.0))
  x = (elev / jnp.pi + 0.5) * (st.sky_bins - 1)
  i0 = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, st.sky_bins - 2)
  w = x - i0.astype(jnp.float32)
  for c, out in enumerate((r_out, g_out, b_out)):
    sky_c = sky_ref[i0 * 3 + c] * (1.0 - w) + sky_ref[i0 * 3 + 3 + c] * w
    out[...] = jnp.where(hit, color[c], sky_c)
  s_out[...] = jnp.where(hit, col("seg_id").astype(jnp.int32), -1)


# Inline every primitive's test (unroll=None on a GPU) only in scenes up to this many primitives.
# Triton's compile of the inlined kernel grows faster than its size (docs/PERF_NOTES.md): on an
# H100 cheetah's 9 compile in ~38 s with the env step, while quadruped's 23 had not compiled after
# ~180 s (forty-second session) and rolled took 26.8 s with the physics and rendered 8192 frames
# at 72,081 frames/s; the 37 of the all-features test model never finished either.
UNROLL_MAX_PRIMITIVES = 16


def default_unroll(st: Static, interpret: bool) -> bool:
  """render()'s unroll=None: inline on a GPU (the form the ray kernels were timed in) for scenes
  of at most UNROLL_MAX_PRIMITIVES primitives; rolled loops otherwise and in the interpreter."""
  return not interpret and len(st.types) <= UNROLL_MAX_PRIMITIVES


def render(st: Static, prims, light_xform, *, block: int = 256, interpret=None, unroll=None):
  """(rgb f32 [P, 3] before rounding, segmentation int32 [P]) of one frame.

  prims: `raytrace.pack(pos, mat, size, cam_pos, cam_mat, flags)` of the frame's N primitives;
  light_xform: f32 [L, 6], each model light's world position and unit direction
  (`shading.light_poses`). vmap adds a grid axis; the static arrays stay unbatched.
  interpret: None = Pallas' interpreter unless on GPU (CPU use is for tests: slow). unroll:
  inline every primitive (`raytrace.nearest_loop`); None = `default_unroll` (on a GPU for scenes
  of at most UNROLL_MAX_PRIMITIVES, loops otherwise and in the interpreter)."""
  assert block > 0 and block & (block - 1) == 0, f"block must be a power of two, got {block}"
  if interpret is None:
    interpret = jax.default_backend() != "gpu"
  if unroll is None:
    unroll = default_unroll(st, interpret)
  n_pix = st.rays[0].shape[0]
  block = min(block, 1 << max(n_pix - 1, 0).bit_length())
  padded = -(-n_pix // block) * block
  # padded lanes get an empty [1, 0] window: they never hit
  fills = (0.0, 0.0, -1.0, 1.0, 0.0)
  rays = [jnp.pad(jnp.asarray(a), (0, padded - n_pix), constant_values=f)
          for a, f in zip(st.rays, fills)]
  whole = [raytrace.pad_pow2(jnp.asarray(a, jnp.float32)) for a in (
      prims, jnp.reshape(light_xform, (-1,)), st.table, st.textures, st.sky)]
  lane = pl.BlockSpec((block,), lambda i: (i,))
  full = lambda a: pl.BlockSpec(a.shape, lambda i: (0,))
  params = None
  if not interpret:
    from jax.experimental.pallas import triton as pl_triton  # pylint: disable=g-import-not-at-top
    params = pl_triton.CompilerParams(num_warps=4, num_stages=1)
  f32 = jax.ShapeDtypeStruct((padded,), jnp.float32)
  r, g, b, seg = pl.pallas_call(
      lambda *refs: _kernel(*refs, st=st, unroll=bool(unroll)),
      out_shape=(f32, f32, f32, jax.ShapeDtypeStruct((padded,), jnp.int32)),
      grid=(padded // block,),
      in_specs=[lane] * 5 + [full(a) for a in whole],
      out_specs=(lane,) * 4,
      interpret=interpret,
      compiler_params=params,
      name="render_fused",
  )(*rays, *whole)
  return jnp.stack([r[:n_pix], g[:n_pix], b[:n_pix]], -1), seg[:n_pix]
