"""Renderer tests: analytic intersections, shapes/dtypes under jit + vmap + nested vmap, background
labels, light poses, and silhouette IoU >= 0.9 against mujoco.Renderer on 20 random states per task.
"""

import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_infopower import envs
from mjx_infopower import render
from mjx_infopower.render import cull
from mjx_infopower.render import intersect
from mjx_infopower.render import reference
from mjx_infopower.render import renderer as renderer_lib
from mjx_infopower.render import shading
from mjx_infopower.render import tendon

# ---------------------------------------------------------------- intersections, hand-made rays

INF = np.inf
# (type, size, origin, direction, expected t, expected local normal at the hit or None)
RAYS = [
    (intersect.SPHERE, (1, 0, 0), (0, 0, -5), (0, 0, 1), 4.0, (0, 0, -1)),
    (intersect.SPHERE, (1, 0, 0), (0, 0, 0), (1, 0, 0), 1.0, (1, 0, 0)),       # from inside
    (intersect.SPHERE, (1, 0, 0), (0, 2, -5), (0, 0, 1), INF, None),           # passes beside
    (intersect.SPHERE, (1, 0, 0), (0, 0, -5), (0, 0, 2), 2.0, (0, 0, -1)),     # non-unit dir
    (intersect.ELLIPSOID, (1, 2, 3), (0, -10, 0), (0, 1, 0), 8.0, (0, -1, 0)),
    (intersect.ELLIPSOID, (1, 2, 3), (-10, 0, 0), (1, 0, 0), 9.0, (-1, 0, 0)),
    (intersect.ELLIPSOID, (1, 2, 3), (0, 0, 10), (0, 0, -1), 7.0, (0, 0, 1)),
    (intersect.CAPSULE, (0.5, 1, 0), (0, 0, 10), (0, 0, -1), 8.5, (0, 0, 1)),   # top cap 1 + .5
    (intersect.CAPSULE, (0.5, 1, 0), (-5, 0, 0.5), (1, 0, 0), 4.5, (-1, 0, 0)),  # side
    (intersect.CAPSULE, (0.5, 1, 0), (-5, 0, 1.2), (1, 0, 0), 5 - np.sqrt(0.25 - 0.04), None),
    (intersect.CAPSULE, (0.5, 1, 0), (-5, 0, 1.6), (1, 0, 0), INF, None),
    (intersect.CYLINDER, (0.5, 1, 0), (0, 0, 10), (0, 0, -1), 9.0, (0, 0, 1)),   # flat cap
    (intersect.CYLINDER, (0.5, 1, 0), (-5, 0, 0.5), (1, 0, 0), 4.5, (-1, 0, 0)),
    (intersect.CYLINDER, (0.5, 1, 0), (-5, 0, 1.2), (1, 0, 0), INF, None),       # above the cap
    (intersect.CYLINDER, (0.5, 1, 0), (0.3, 0, -10), (0, 0, 1), 9.0, (0, 0, -1)),
    (intersect.BOX, (1, 2, 3), (5, 0, 0), (-1, 0, 0), 4.0, (1, 0, 0)),
    (intersect.BOX, (1, 2, 3), (0, 0, -10), (0, 0, 1), 7.0, (0, 0, -1)),
    (intersect.BOX, (1, 2, 3), (5, 3, 0), (-1, 0, 0), INF, None),
    (intersect.BOX, (1, 2, 3), (0, 0, 0), (0, 1, 0), 2.0, (0, 1, 0)),           # from inside
    (intersect.PLANE, (1, 1, 0), (0, 0, 2), (0, 0, -1), 2.0, (0, 0, 1)),
    (intersect.PLANE, (1, 1, 0), (0, 0, -2), (0, 0, 1), INF, None),             # back face
    (intersect.PLANE, (1, 1, 0), (3, 0, 2), (0, 0, -1), INF, None),             # off the rectangle
    (intersect.PLANE, (0, 0, 0), (3, 0, 2), (0, 0, -1), 2.0, (0, 0, 1)),        # infinite plane
    (intersect.PLANE, (1, 1, 0), (0, 0, 2), (1, 0, 0), INF, None),              # parallel
]


@pytest.mark.parametrize("typ,size,o,d,t_want,n_want", RAYS)
def test_intersection_hand_made_ray(typ, size, o, d, t_want, n_want):
  size, o, d = (np.asarray(x, np.float32) for x in (size, o, d))
  t = float(intersect.HIT[typ](o, d, size))
  if np.isinf(t_want):
    assert np.isinf(t), (intersect.NAMES[typ], t)
    return
  np.testing.assert_allclose(t, t_want, rtol=1e-5, atol=1e-5, err_msg=intersect.NAMES[typ])
  if n_want is not None:
    n = np.asarray(intersect.NORMAL[typ](o + t * d, size))
    np.testing.assert_allclose(n, n_want, atol=1e-5, err_msg=intersect.NAMES[typ])


def test_catenary_keeps_length_and_endpoints():
  x0, x1 = jnp.array([0.0, 0.0, 0.0]), jnp.array([0.2, 0.0, -0.1])
  up = jnp.array([0.0, 0.0, 1.0])
  pts = np.asarray(tendon.catenary_points(x0, x1, up, 0.4, 29))
  np.testing.assert_allclose(pts[0], x0, atol=1e-6)
  np.testing.assert_allclose(pts[-1], x1, atol=1e-6)
  poly = np.linalg.norm(np.diff(pts, axis=0), axis=-1).sum()
  assert 0.38 < poly <= 0.4 + 1e-4, poly      # inscribed polyline of a 0.4 m string
  assert pts[:, 2].min() < -0.1 - 0.05, pts[:, 2].min()   # it sags below the lower end
  taut = np.asarray(tendon.catenary_points(x0, x1, up, 0.1, 29))   # shorter than the distance
  np.testing.assert_allclose(taut, np.linspace(x0, x1, 29), atol=1e-6)


# ---------------------------------------------------------------- a hand-made scene

BALL_XML = """
<mujoco>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <body><joint type="free"/><geom name="ball" type="sphere" size="0.5" rgba="1 0 0 1"/></body>
    <camera name="front" pos="0 -3 0" xyaxes="1 0 0 0 0 1"/>
    <camera name="away" pos="0 -3 0" xyaxes="-1 0 0 0 0 1"/>
  </worldbody>
</mujoco>
"""


def _ball_frames(camera, size=16):
  m = mujoco.MjModel.from_xml_string(BALL_XML)
  renderer = render.make_renderer(m, camera=camera, height=size, width=size)
  mx = mjx.put_model(m, impl="jax")
  out = jax.jit(lambda d: renderer.render(render.pose(mx, d)))(mjx.make_data(mx))
  return m, np.asarray(out["rgb"]), np.asarray(out["segmentation"])


def test_background_is_minus_one_and_sphere_silhouette_is_exact():
  m, rgb, seg = _ball_frames(camera=1)
  assert (seg == -1).all(), np.unique(seg)
  assert (rgb == 0).all(), "no skybox in this model: MuJoCo's clear colour is black"
  m, rgb, seg = _ball_frames(camera=0)
  # a ray hits the ball iff its angle to the view axis is below asin(r / distance)
  rays = render.camera_rays(float(m.cam_fovy[0]), 16, 16)
  angle = np.arccos(-rays[:, 2]).reshape(16, 16)
  want = angle < np.arcsin(0.5 / 3.0)
  np.testing.assert_array_equal(seg == 0, want)
  assert set(np.unique(seg)) == {-1, 0}
  assert (rgb[want][:, 0] > rgb[want][:, 1]).all(), "a red ball should look red"


SPOT_XML = """
<mujoco>
  <visual><headlight ambient="0 0 0" diffuse="{head} {head} {head}" specular="0 0 0"/></visual>
  <worldbody>
    <light pos="0 0 1" dir="0 0 -1" cutoff="45" exponent="10" diffuse="1 1 1"/>
    <geom name="floor" type="plane" size="{half} {half} {grid}" rgba=".5 .5 .5 1"/>
    <camera name="down" pos="0 0 0.75" xyaxes="1 0 0 0 1 0" fovy="30"/>
    <body pos="5 5 1"><joint type="slide"/><geom type="sphere" size=".01"/></body>
  </worldbody>
</mujoco>
"""


def _spot_floor(half, grid, head=0.0, size=16):
  m = mujoco.MjModel.from_xml_string(SPOT_XML.format(half=half, grid=grid, head=head))
  renderer = render.make_renderer(m, camera=0, height=size, width=size)
  mx = mjx.put_model(m, impl="jax")
  out = jax.jit(lambda d: renderer.render(render.pose(mx, d)))(mjx.make_data(mx))
  assert (np.asarray(out["segmentation"]) == 0).all()        # the view holds only the floor
  return np.asarray(out["rgb"], float)[..., 0]


def test_planes_are_lit_per_vertex_on_their_grid():
  """MuJoCo lights a plane at its `size[2]` grid's vertices (reacher's floor, one cell): under a
  spot light its four corners get the same light, so the floor is flat; a fine grid follows the
  spot's falloff (brighter under the light). The headlight shines along the camera's axis: a
  floor facing the camera gets the same n.l everywhere."""
  one_cell = _spot_floor(half=0.3, grid=10.0)
  assert one_cell.max() - one_cell.min() <= 1.0, (one_cell.min(), one_cell.max())
  # the corners' light: 0.5 grey x spot cos^10 x n.l at (0.3, 0.3) from 1 m, in 0-255
  cos = 1.0 / np.sqrt(1.0 + 2 * 0.3 ** 2)
  assert abs(one_cell.mean() - 255 * 0.5 * cos ** 10 * cos) <= 1.5, one_cell.mean()
  fine = _spot_floor(half=0.3, grid=0.01)
  assert fine[8, 8] - fine[0, 0] >= 10.0, (fine[8, 8], fine[0, 0])
  head = _spot_floor(half=0.3, grid=10.0, head=0.5) - one_cell
  assert head.max() - head.min() <= 1.0 and abs(head.mean() - 255 * 0.5 * 0.5) <= 1.0, head.mean()


def test_bad_input_errors():
  m = mujoco.MjModel.from_xml_string(BALL_XML)
  with pytest.raises(ValueError, match="camera 5 out of range"):
    render.make_renderer(m, camera=5)
  with pytest.raises(TypeError, match="mujoco.MjModel"):
    render.make_renderer("walker")
  mesh_xml = """<mujoco><asset><mesh name="tet" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/></asset>
    <worldbody><geom name="rock" type="mesh" mesh="tet"/><camera name="c" pos="0 -3 0"/>
    </worldbody></mujoco>"""
  with pytest.raises(ValueError, match="rock.*mesh"):
    render.make_renderer(mujoco.MjModel.from_xml_string(mesh_xml))


# ---------------------------------------------------------------- the tasks

def _task_models():
  """One task per model family in envs.TASKS: (task, mj_model, camera)."""
  seen, out = set(), []
  for name in envs.TASKS:
    family = name.split("-")[0]
    if family not in seen:
      seen.add(family)
      out.append(name)
  return out


TASKS = _task_models()


@pytest.fixture(scope="module")
def walker():
  return _env_model("walker-walk")


def test_jit_vmap_nested_vmap_shapes_dtypes(walker):
  m, camera = walker
  renderer = render.make_renderer(m, camera=camera, height=12, width=16)
  assert renderer.camera == camera and renderer.floor_geom_ids == (0,)
  mx = mjx.put_model(m, impl="jax")
  dx = mjx.make_data(mx)
  states = reference.random_states(m, 6, seed=3, rollout_steps=0)
  qpos = jnp.asarray(np.stack([s[0] for s in states]), jnp.float32).reshape(2, 3, -1)

  def one(q):
    return renderer.render(render.pose(mx, dx.replace(qpos=q)))

  out = jax.jit(jax.vmap(jax.vmap(one)))(qpos)
  assert out["rgb"].shape == (2, 3, 12, 16, 3) and out["rgb"].dtype == jnp.uint8
  assert out["segmentation"].shape == (2, 3, 12, 16) and out["segmentation"].dtype == jnp.int32
  single = jax.jit(one)(qpos[1, 2])
  np.testing.assert_array_equal(out["segmentation"][1, 2], single["segmentation"])
  assert np.abs(out["rgb"][1, 2].astype(int) - single["rgb"].astype(int)).max() <= 1
  seg = np.asarray(out["segmentation"])
  assert seg.min() >= -1 and seg.max() < m.ngeom
  assert (seg[:, :, 0] == -1).all(), "the top row of the walker's side view is sky"


@pytest.mark.parametrize("task", ["walker-walk", "finger-spin"])
def test_light_poses_match_mujoco(task):
  m, camera = _env_model(task)
  d = mujoco.MjData(m)
  d.qpos[:] = reference.random_states(m, 1, seed=1)[0][0]
  mujoco.mj_forward(m, d)
  lights = render.make_renderer(m, camera=camera, height=4, width=4).lights
  pos, dir_ = shading.light_poses(lights, mjx.put_data(m, d, impl="jax"))
  np.testing.assert_allclose(pos, d.light_xpos[lights.index], atol=1e-5)
  np.testing.assert_allclose(dir_, d.light_xdir[lights.index], atol=1e-5)


_POSE_FIELDS = ("xpos", "xmat", "subtree_com", "geom_xpos", "geom_xmat", "site_xpos", "site_xmat",
                "cam_xpos", "cam_xmat")


def _stacked_data(m, states):
  """mjx.Data of each state after mujoco.mj_forward (pose fields only), batched on axis 0."""
  d = mujoco.MjData(m)
  fields = {k: [] for k in _POSE_FIELDS}
  for qpos, qvel in states:
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(m, d)
    for k in _POSE_FIELDS:
      x = np.array(getattr(d, k), np.float32)
      fields[k].append(x.reshape(-1, 3, 3) if k.endswith("xmat") else x)
  template = mjx.put_data(m, d, impl="jax")
  stacked = {k: jnp.asarray(np.stack(v)) for k, v in fields.items()}
  return template, stacked


def _env_model(task):
  """(mj_model, camera) of envs.make(task); our own loader, with a warning, if envs fails."""
  try:
    env = envs.make(task)
    return env.mj_model, env.camera
  except Exception as e:  # noqa: BLE001 -- an envs failure is envs' test's to report
    warnings.warn(f"envs.make({task!r}) failed ({type(e).__name__}: {e}); "
                  "testing the renderer on render.reference.load_model instead")
    return reference.load_model(task), reference.TASK_CAMERAS[task.split("-")[0]]


@pytest.mark.gl
@pytest.mark.parametrize("task", TASKS)
def test_silhouette_iou_against_mujoco(task):
  """Agent pixels (neither background nor floor) agree with mujoco.Renderer: mean IoU >= 0.9.

  Both draw the same mj_forward'ed states (ours batched with vmap); MJX's own kinematics path
  is covered by the tests above, and compiling only the renderer keeps this test fast.
  """
  m, camera = _env_model(task)
  states = reference.random_states(m, 20, seed=0)
  ref_rgb, ref_seg = reference.reference_frames(m, states, camera, 64, 64)
  renderer = render.make_renderer(m, camera=camera, height=64, width=64)
  template, stacked = _stacked_data(m, states)
  frames = jax.jit(jax.vmap(lambda f: renderer.render(template.replace(**f))))(stacked)
  seg = np.asarray(frames["segmentation"])
  # colours: a loose bound (3-11 of 255 measured; a black or unlit frame is ~80) against gross
  # breakage of lighting, textures or sky; MuJoCo's floor reflections are not reproduced
  mae = np.abs(np.asarray(frames["rgb"], float) - ref_rgb.astype(float)).mean()
  assert mae < 16.0, (task, mae)
  ref = reference.reference_silhouette(m, ref_seg)
  ours = reference.silhouette(seg, renderer.floor_geom_ids)
  assert ref.sum(axis=(1, 2)).min() > 0, f"{task}: agent out of view in some reference frames"
  ious = reference.iou(ref, ours)
  assert ious.mean() >= 0.9, (task, ious.round(3))
  # the floor too: the same pixels are floor in both
  floor_ref = (ref_seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & np.isin(
      ref_seg[..., 0], renderer.floor_geom_ids)
  floor_ours = np.isin(seg, renderer.floor_geom_ids)
  assert reference.iou(floor_ref, floor_ours).mean() >= 0.9, task


# ---------------------------------------------------------------- screen-space culling

# CI runs three (capsules, a tendon string, many primitives); `make test-slow` the other three
# (cartpole is not culled at all: it checks that routing)
_slow = pytest.mark.slow
CULL_TASKS = ["walker-walk", "ball_in_cup-catch", "quadruped-walk",
              pytest.param("cheetah-run", marks=_slow), pytest.param("cartpole-swingup", marks=_slow),
              pytest.param("finger-spin", marks=_slow)]


@pytest.mark.parametrize("task", CULL_TASKS)
def test_culled_and_looped_renders_equal_the_reference(task):
  """cull=True and loop=True (the CPU default) draw what the reference (vectorised passes, no
  culling) draws, shadows included, on random states; cull_k=1 makes most frames need several
  chunks (the while loop) as well."""
  m, camera = _env_model(task)
  states = reference.random_states(m, 3, seed=7, rollout_steps=5)
  template, stacked = _stacked_data(m, states)
  frames = {}
  for name, kw in {"ref": dict(cull=False, loop=False), "cull": dict(cull=True, cull_k=1),
                   "loop": dict(cull=False, loop=True)}.items():
    renderer = render.make_renderer(m, camera=camera, height=32, width=32, **kw)
    fn = jax.jit(jax.vmap(lambda f, r=renderer: r.render(template.replace(**f))))
    frames[name] = jax.tree.map(np.asarray, fn(stacked))
  for name in ("cull", "loop"):
    np.testing.assert_array_equal(frames[name]["segmentation"], frames["ref"]["segmentation"])
    diff = np.abs(frames[name]["rgb"].astype(int) - frames["ref"]["rgb"].astype(int))
    assert diff.max() <= 1, (task, name, diff.max(), (diff > 1).sum())


def _scene_prims(m, camera, data, renderer):
  """pos, mat, size [n_rigid, ...] of the renderer's geoms and sites in mjx.Data `data`."""
  sc = renderer.scene
  rigid = slice(0, sc.n_rigid)
  ids = np.where(sc.source[rigid] == 0, sc.src_id[rigid], sc.ngeom + sc.src_id[rigid])
  pos = np.concatenate([data.geom_xpos, data.site_xpos])[ids]
  mat = np.concatenate([data.geom_xmat, data.site_xmat]).reshape(-1, 3, 3)[ids]
  return sc, pos, mat, np.asarray(sc.size[rigid])


@pytest.mark.parametrize("task", ["walker-walk", "quadruped-walk"])
def test_view_cull_mask_keeps_every_hit(task):
  """Every (pixel, primitive) pair with a hit in front of the camera has the primitive in its
  tile's candidates, on random states: the mask is conservative, not only the final image."""
  m, camera = _env_model(task)
  size = 32
  renderer = render.make_renderer(m, camera=camera, height=size, width=size)
  rays = render.camera_rays(float(m.cam_fovy[camera]), size, size)
  planes = cull.tile_planes(float(m.cam_fovy[camera]), size, size, 4, 8)
  d = mujoco.MjData(m)
  kept = []
  for qpos, qvel in reference.random_states(m, 4, seed=11, rollout_steps=5):
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(m, d)
    sc, pos, mat, sz = _scene_prims(m, camera, d, renderer)
    cam_pos, cam_mat = d.cam_xpos[camera], d.cam_xmat[camera].reshape(3, 3)
    dirs = rays @ cam_mat.T
    for typ, a, b in sc.slices:
      if typ == intersect.PLANE:
        continue
      t = np.asarray(renderer_lib._hits(typ, pos[a:b], mat[a:b], sz[a:b], cam_pos, dirs))
      hit_tiles = cull.to_tiles(jnp.asarray(np.isfinite(t)), size, size, 4, 8).any(axis=1)
      mask = cull.view_mask(jnp.asarray(planes), cam_pos, cam_mat, pos[a:b],
                            cull.bounding_radius(typ, jnp.asarray(sz[a:b])))
      assert not np.any(np.asarray(hit_tiles) & ~np.asarray(mask)), (task, typ)
      kept.append(np.asarray(mask).ravel())
  assert np.concatenate(kept).mean() < 0.5, "culling should drop most tile x primitive pairs"


@pytest.mark.parametrize("directional", [False, True])
def test_shadow_cull_mask_keeps_every_occluder(directional):
  """cull.shadow_mask keeps every primitive that a relevant shadow ray meets before its max_t,
  for random tiles of rays (spread origins, a point light or a directional one) and random
  spheres, capsules, boxes, cylinders and ellipsoids."""
  rng = np.random.default_rng(5)
  n_tiles, per_tile, n = 16, 16, 24
  origins = rng.normal(size=(n_tiles, 1, 3)) + 0.3 * rng.normal(size=(n_tiles, per_tile, 3))
  light = np.array([0.3, -0.2, 4.0])
  if directional:
    dirs = np.broadcast_to(light / np.linalg.norm(light), origins.shape)
    max_t = np.full(origins.shape[:2], np.inf)
  else:
    to_l = light - origins
    max_t = np.linalg.norm(to_l, axis=-1)
    dirs = to_l / max_t[..., None]
  relevant = rng.random(origins.shape[:2]) < 0.7
  centres = rng.normal(size=(n, 3)) * 1.5 + np.array([0, 0, 1.5])
  sizes = rng.uniform(0.05, 0.4, size=(n, 3))
  quats = rng.normal(size=(n, 4))
  mats = np.stack([_quat_mat(q) for q in quats])
  args = [jnp.asarray(x, jnp.float32) for x in (origins, dirs, max_t)]
  o_flat, d_flat, t_flat = (x.reshape((n_tiles * per_tile,) + x.shape[2:]) for x in args)
  kept = 0
  for typ in (intersect.SPHERE, intersect.CAPSULE, intersect.BOX, intersect.CYLINDER,
              intersect.ELLIPSOID):
    mask = np.asarray(cull.shadow_mask(*args, jnp.asarray(relevant), jnp.asarray(centres, jnp.float32),
                                       cull.bounding_radius(typ, jnp.asarray(sizes, jnp.float32))))
    t = np.asarray(renderer_lib._hits(typ, jnp.asarray(centres, jnp.float32),
                                      jnp.asarray(mats, jnp.float32),
                                      jnp.asarray(sizes, jnp.float32), o_flat, d_flat))
    blocked = (t < np.asarray(t_flat)[:, None]).reshape(n_tiles, per_tile, n) & relevant[..., None]
    assert blocked.any(), "the random scene should have some occluders"
    assert not np.any(blocked.any(axis=1) & ~mask), intersect.NAMES[typ]
    kept += mask.mean()
  assert kept / 5 < 0.8, "culling should drop some tile x primitive pairs"


def _quat_mat(q):
  q = q / np.linalg.norm(q)
  out = np.zeros(9)
  mujoco.mju_quat2Mat(out, q)
  return out.reshape(3, 3)


def _dot_precisions(jaxpr):
  """The precision of every dot_general in a jaxpr, sub-jaxprs (loops, conds, pjit) included."""
  out = []
  for eqn in jaxpr.eqns:
    if eqn.primitive.name == "dot_general":
      out.append(eqn.params["precision"])
    todo = list(eqn.params.values())
    while todo:
      v = todo.pop()
      if isinstance(v, (tuple, list)):
        todo += list(v)
      elif hasattr(v, "eqns"):
        out += _dot_precisions(v)
      elif hasattr(getattr(v, "jaxpr", None), "eqns"):
        out += _dot_precisions(v.jaxpr)
  return out


@pytest.mark.parametrize("task,kw", [("walker-walk", {"loop": False, "cull": False}),
                                     ("walker-walk", {"loop": True}),
                                     ("ball_in_cup-catch", {"cull": True})])
def test_renderer_matmuls_ask_for_full_f32(task, kw):
  """Every matmul of the XLA renderer asks for HIGHEST precision: a GPU otherwise runs them in
  TF32 (10-bit mantissa), which moved 0.26% of walker's RGB values by > 1 on an H100 (seventh
  session, scripts/check_render_impls.py). Checked in the traced program, so it holds here too."""
  m = reference.load_model(task)
  mx = mjx.put_model(m, impl="jax")
  r = render.make_renderer(m, camera=reference.TASK_CAMERAS[task.split("-")[0]], impl="xla", **kw)
  data = jax.eval_shape(lambda: mjx.make_data(mx))  # shapes suffice; MJX's own code stays out
  jaxpr = jax.make_jaxpr(r.render)(data).jaxpr
  precisions = _dot_precisions(jaxpr)
  assert precisions, "no matmul traced: the check would pass vacuously"
  hi = jax.lax.Precision.HIGHEST
  low = [p for p in precisions if p is None or any(q != hi for q in (p if isinstance(p, tuple) else (p,)))]
  assert not low, low
