"""Analytic ray-primitive intersections and surface normals, in the primitive's local frame.

Every `hit_*` takes ray origins `o` and directions `d` (local frame, shape [..., 3], `d` need not be
unit length), and the MuJoCo geom `size` ([..., 3], broadcastable), and returns the smallest ray
parameter `t > EPS` of a hit ([...]), or `+inf` where the ray misses. Frames and sizes follow MuJoCo
(mjGEOM_*): capsules and cylinders lie along local z with half-length size[1]; boxes have half-sizes
size[0:3]; ellipsoids radii size[0:3]; planes are the local z=0 rectangle |x|<=size[0], |y|<=size[1]
(0 means infinite), seen from +z only (as MuJoCo draws them).

Every `normal_*` takes a local surface point `p` ([..., 3]) and `size` and returns the outward unit
normal ([..., 3]). The renderer evaluates `hit_*` on all pixels x primitives of that type and the
normals only on each pixel's nearest hit, so hits are branch-free (`jnp.where`) and normals cheap.
"""

import jax.numpy as jnp
import numpy as np

EPS = 1e-6
INF = jnp.inf

# MuJoCo's mjtGeom values for the types rendered here.
PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX = 0, 2, 3, 4, 5, 6
SUPPORTED = (PLANE, SPHERE, CAPSULE, ELLIPSOID, CYLINDER, BOX)
NAMES = {PLANE: "plane", 1: "hfield", SPHERE: "sphere", CAPSULE: "capsule",
         ELLIPSOID: "ellipsoid", CYLINDER: "cylinder", BOX: "box", 7: "mesh", 8: "sdf"}


def dot3(a, b):
  """Explicit component sum (not a reduction): keeps XLA's elementwise fusion in one loop."""
  return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _first_root(a, b, c):
  """Smallest root t > EPS of a t^2 + 2 b t + c = 0, +inf if none (a > 0)."""
  disc = b * b - a * c
  sq = jnp.sqrt(jnp.maximum(disc, 0.0))
  t0 = (-b - sq) / a
  t1 = (-b + sq) / a
  t = jnp.where(t0 > EPS, t0, t1)
  return jnp.where((disc >= 0.0) & (t > EPS), t, INF)


def hit_plane(o, d, size):
  """Plane z=0, finite rectangle where size[0:2] > 0; front face (+z) only."""
  t = -o[..., 2] / jnp.where(d[..., 2] < 0.0, d[..., 2], -1.0)
  x = o[..., 0] + t * d[..., 0]
  y = o[..., 1] + t * d[..., 1]
  sx, sy = size[..., 0], size[..., 1]
  inside = ((sx <= 0.0) | (jnp.abs(x) <= sx)) & ((sy <= 0.0) | (jnp.abs(y) <= sy))
  ok = (d[..., 2] < 0.0) & (o[..., 2] > 0.0) & (t > EPS) & inside
  return jnp.where(ok, t, INF)


def hit_sphere(o, d, size):
  r = size[..., 0]
  return _first_root(dot3(d, d), dot3(o, d), dot3(o, o) - r * r)


def hit_ellipsoid(o, d, size):
  """Scales space so the ellipsoid is the unit sphere; t is unchanged by the scaling."""
  os_, ds = o / size, d / size
  return _first_root(dot3(ds, ds), dot3(os_, ds), dot3(os_, os_) - 1.0)


def _near_side(o, d, r):
  """Near root t of the infinite cylinder x^2+y^2=r^2 around z, and whether the ray meets it.

  A ray parallel to the axis gives t -> -inf with the sign of z(t) telling which end it comes
  from, which is what the cap tests below need."""
  a = jnp.maximum(d[..., 0] ** 2 + d[..., 1] ** 2, 1e-12)
  b = o[..., 0] * d[..., 0] + o[..., 1] * d[..., 1]
  c = o[..., 0] ** 2 + o[..., 1] ** 2 - r * r
  disc = b * b - a * c
  t = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / a
  return t, disc >= 0.0


def hit_capsule(o, d, size):
  """One cylinder quadratic, then one sphere at the end the ray comes from (Quilez's capsule):
  valid for origins outside the capsule, which camera and shadow rays are."""
  r, h = size[..., 0], size[..., 1]
  t_side, meets = _near_side(o, d, r)
  z = o[..., 2] + t_side * d[..., 2]
  body = meets & (jnp.abs(z) <= h) & (t_side > EPS)
  end = jnp.where(z > 0.0, h, -h)
  ocz = o[..., 2] - end
  b = o[..., 0] * d[..., 0] + o[..., 1] * d[..., 1] + ocz * d[..., 2]
  c = o[..., 0] ** 2 + o[..., 1] ** 2 + ocz * ocz - r * r
  t_cap = _first_root(dot3(d, d), b, c)
  return jnp.where(body, t_side, jnp.where(meets & (jnp.abs(z) > h), t_cap, INF))


def hit_cylinder(o, d, size):
  """Side quadratic, else the flat cap on the side the ray comes from."""
  r, h = size[..., 0], size[..., 1]
  t_side, meets = _near_side(o, d, r)
  z = o[..., 2] + t_side * d[..., 2]
  body = meets & (jnp.abs(z) <= h) & (t_side > EPS)
  dz = jnp.where(jnp.abs(d[..., 2]) > 1e-12, d[..., 2], 1e-12)
  t_cap = (jnp.where(z > 0.0, h, -h) - o[..., 2]) / dz
  x = o[..., 0] + t_cap * d[..., 0]
  y = o[..., 1] + t_cap * d[..., 1]
  cap = meets & (jnp.abs(z) > h) & (t_cap > EPS) & (x * x + y * y <= r * r)
  return jnp.where(body, t_side, jnp.where(cap, t_cap, INF))


def hit_box(o, d, size):
  """Slab method."""
  tnear, tfar = -INF, INF
  for i in range(3):  # slabs, one axis at a time (elementwise, no reductions)
    inv = 1.0 / jnp.where(jnp.abs(d[..., i]) > 1e-12, d[..., i], 1e-12)
    t1 = (-size[..., i] - o[..., i]) * inv
    t2 = (size[..., i] - o[..., i]) * inv
    tnear = jnp.maximum(tnear, jnp.minimum(t1, t2))
    tfar = jnp.minimum(tfar, jnp.maximum(t1, t2))
  t = jnp.where(tnear > EPS, tnear, tfar)
  return jnp.where((tnear <= tfar) & (t > EPS), t, INF)


def _unit(v):
  return v / jnp.maximum(jnp.sqrt(dot3(v, v)), 1e-12)[..., None]


def normal_plane(p, size):
  del size
  return jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0], p.dtype), p.shape)


def normal_sphere(p, size):
  del size
  return _unit(p)


def normal_ellipsoid(p, size):
  return _unit(p / (size * size))


def normal_capsule(p, size):
  h = size[..., 1]
  axis = jnp.clip(p[..., 2], -h, h)
  return _unit(p - jnp.stack([jnp.zeros_like(axis), jnp.zeros_like(axis), axis], axis=-1))


def normal_cylinder(p, size):
  r, h = size[..., 0], size[..., 1]
  rho = jnp.sqrt(p[..., 0] ** 2 + p[..., 1] ** 2)
  cap = jnp.abs(jnp.abs(p[..., 2]) - h) < jnp.abs(rho - r)
  side = _unit(jnp.stack([p[..., 0], p[..., 1], jnp.zeros_like(rho)], axis=-1))
  capn = jnp.stack([jnp.zeros_like(rho), jnp.zeros_like(rho), jnp.sign(p[..., 2])], axis=-1)
  return jnp.where(cap[..., None], capn, side)


def normal_box(p, size):
  q = jnp.abs(p) / size
  axis = jnp.argmax(q, axis=-1)
  onehot = (jnp.arange(3) == axis[..., None]).astype(p.dtype)
  return onehot * jnp.sign(p)


HIT = {PLANE: hit_plane, SPHERE: hit_sphere, CAPSULE: hit_capsule, ELLIPSOID: hit_ellipsoid,
       CYLINDER: hit_cylinder, BOX: hit_box}
NORMAL = {PLANE: normal_plane, SPHERE: normal_sphere, CAPSULE: normal_capsule,
          ELLIPSOID: normal_ellipsoid, CYLINDER: normal_cylinder, BOX: normal_box}


def check_supported(types, names):
  """Raises a ValueError naming every visible primitive whose type has no intersector."""
  bad = [f"{n} ({NAMES.get(int(t), int(t))})" for t, n in zip(np.asarray(types), names)
         if int(t) not in SUPPORTED]
  if bad:
    raise ValueError(
        "render: no ray intersector for visible geoms/sites " + ", ".join(bad)
        + f"; supported types: {[NAMES[t] for t in SUPPORTED]}. Hide them (alpha 0 or group >= 3).")
