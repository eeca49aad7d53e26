"""kernels/raytrace.py against its pure-JAX references (render.renderer.trace / occluded), on fresh
random scenes and rays, and through the whole renderer; kernels/render_fused.py (the whole frame)
against the XLA renderer on whole frames; plus both kernels' lowering to Triton for CUDA, checked
here on the CPU (jax.export lowers without a GPU; only PTX compilation needs one)."""

import sys

import jax
import mujoco
import jax.numpy as jnp
import numpy as np
import pytest

from kernels import raytrace, render_fused
from mjx_infopower import render
from mjx_infopower.render import intersect, reference
from mjx_infopower.render import renderer as renderer_lib
from mjx_infopower.render import scene as scene_lib

sys.path.insert(0, "scripts")
from bench_render import posed_batch  # noqa: E402  (random posed states of a task)

# every supported type, runs of one type contiguous as in render.scene (a plane first, like a floor)
TYPES = (intersect.PLANE, intersect.SPHERE, intersect.SPHERE, intersect.CAPSULE, intersect.CAPSULE,
         intersect.CAPSULE, intersect.ELLIPSOID, intersect.CYLINDER, intersect.BOX, intersect.BOX,
         intersect.CAPSULE)


class _Slices:
  """The one field of render.scene.Scene that trace/occluded read."""

  def __init__(self, types):
    self.slices = tuple(scene_lib.type_runs(types))


def _rotations(rng, n):
  q = rng.normal(size=(n, 4))
  w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
  return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                   2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                   2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], 1).reshape(n, 3, 3)


def _scene(seed, n_rays=777):
  """Random primitives around the origin (a finite floor below them) and camera rays at them."""
  rng = np.random.default_rng(seed)
  n = len(TYPES)
  pos = rng.uniform(-1, 1, (n, 3))
  mat = _rotations(rng, n)
  size = rng.uniform(0.1, 0.5, (n, 3))
  pos[0], mat[0], size[0] = (0.0, 0.0, -1.5), np.eye(3), (2.0, 3.0, 0.1)
  cam = rng.uniform(-0.5, 0.5, 3) + (0.0, -3.5, 1.0)
  dirs = rng.uniform(-1.5, 1.5, (n_rays, 3)) - cam
  dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
  t_lo, t_hi = rng.uniform(0.0, 0.5, n_rays), rng.uniform(3.0, 8.0, n_rays)
  origins = rng.uniform(-2, 2, (n_rays, 3))
  max_t = rng.uniform(0.2, 3.0, n_rays)
  f32 = lambda x: jnp.asarray(x, jnp.float32)
  return tuple(map(f32, (pos, mat, size, cam, dirs, t_lo, t_hi, origins, max_t)))


@pytest.mark.parametrize("seed", [0])
def test_nearest_hit_matches_trace(seed):
  pos, mat, size, cam, dirs, t_lo, t_hi, _, _ = _scene(seed)
  t_ref, i_ref = renderer_lib.trace(_Slices(TYPES), pos, mat, size, cam, dirs, t_lo, t_hi)
  t_k, i_k = raytrace.nearest_hit(TYPES, raytrace.pack(pos, mat, size, cam), dirs, t_lo, t_hi,
                                  block=128)
  t_ref, i_ref, t_k, i_k = map(np.asarray, (t_ref, i_ref, t_k, i_k))
  hit = np.isfinite(t_ref)
  assert 0.3 < hit.mean() < 1.0, hit.mean()            # the test sees both hits and misses
  assert len(set(i_ref[hit])) >= 6, set(i_ref[hit])    # and many primitives
  # the kernel sums the local-frame products in another order: a ray grazing an edge may flip
  assert (np.isfinite(t_k) == hit).mean() >= 0.998
  same = (i_k == i_ref) & hit & np.isfinite(t_k)
  assert same.sum() >= 0.998 * hit.sum(), (same.sum(), hit.sum())
  np.testing.assert_allclose(t_k[same], t_ref[same], rtol=1e-4, atol=1e-5)
  assert np.all(i_k[~np.isfinite(t_k)] == 0)           # misses report index 0, as trace does


@pytest.mark.parametrize("seed", [2])
def test_occluded_matches_reference(seed):
  pos, mat, size, _, dirs, _, _, origins, max_t = _scene(seed)
  ref = np.asarray(renderer_lib.occluded(_Slices(TYPES), pos, mat, size, origins, dirs, max_t))
  got = np.asarray(raytrace.occluded(TYPES, raytrace.pack(pos, mat, size), origins, dirs, max_t,
                                     block=256))
  assert 0.05 < ref.mean() < 0.95, ref.mean()
  assert (got == ref).mean() >= 0.998, (got != ref).sum()


def test_unrolled_equals_looped():
  """nearest_loop inlined per primitive (the GPU default) = one loop per run of a type."""
  pos, mat, size, cam, dirs, t_lo, t_hi, origins, max_t = _scene(3, n_rays=300)
  prims = raytrace.pack(pos, mat, size, cam)
  for kw in ({}, {"origins": origins, "skip": (intersect.PLANE,), "strict_hi": True}):
    lo = t_lo if not kw else jnp.zeros_like(max_t)
    hi = t_hi if not kw else max_t
    a = raytrace.nearest_hit(TYPES, prims, dirs, lo, hi, unroll=True, **kw)
    b = raytrace.nearest_hit(TYPES, prims, dirs, lo, hi, unroll=False, **kw)
    for x, y in zip(a, b):
      np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_vmap_over_frames_equals_each_frame():
  pos, mat, size, cam, dirs, t_lo, t_hi, _, _ = _scene(4, n_rays=300)
  cams = jnp.stack([cam, cam + 0.2, cam - 0.3])
  one = lambda c: raytrace.nearest_hit(TYPES, raytrace.pack(pos, mat, size, c), dirs, t_lo, t_hi)
  t_b, i_b = jax.vmap(one)(cams)
  for k in range(3):
    t_k, i_k = one(cams[k])
    np.testing.assert_array_equal(np.asarray(i_b[k]), np.asarray(i_k))
    np.testing.assert_array_equal(np.asarray(t_b[k]), np.asarray(t_k))


def test_lowers_to_triton_for_cuda():
  """The vmapped kernel lowers through Pallas' Triton backend (catches unsupported ops here)."""
  pytest.importorskip("jax._src.pallas.triton.pallas_call_registration")
  p = 4096

  def frame(prims, dirs, lo, hi, origins):
    t, i = raytrace.nearest_hit(TYPES, prims, dirs, lo, hi, interpret=False)
    return t, i, raytrace.occluded(TYPES, prims, origins, dirs, hi, interpret=False)

  args = (jnp.zeros((4, (len(TYPES) + 1) * raytrace.STRIDE)), jnp.ones((p, 3)), jnp.zeros(p),
          jnp.ones(p), jnp.ones((p, 3)))
  check = jax.export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")
  exported = jax.export.export(jax.jit(jax.vmap(frame, in_axes=(0, None, None, None, None))),
                               platforms=["cuda"], disabled_checks=[check])(*args)
  text = exported.mlir_module()
  assert text.count("xla.gpu.triton") == 2, text.count("xla.gpu.triton")
  assert "grid_x = 8 : i32, grid_y = 4 : i32" in text   # 4096 rays / 512 per block, 4 frames


@pytest.mark.parametrize("task", ["walker-walk"])
def test_renderer_pallas_matches_xla(task):
  """Whole frames (shadows on): same segmentation and RGB as the XLA renderer."""
  m = reference.load_model(task)
  camera = reference.TASK_CAMERAS[task.split("-")[0]]
  template, fields = posed_batch(m, 2, seed=5)
  out = {}
  for impl in ("xla", "pallas"):
    r = render.make_renderer(m, camera=camera, impl=impl, cull=False)
    out[impl] = jax.jit(jax.vmap(lambda f, r=r: r.render(template.replace(**f))))(fields)
  seg_x, seg_p = np.asarray(out["xla"]["segmentation"]), np.asarray(out["pallas"]["segmentation"])
  assert len(np.unique(seg_x)) >= 4, np.unique(seg_x)
  assert (seg_x != seg_p).mean() <= 1e-3
  diff = np.abs(np.asarray(out["xla"]["rgb"], int) - np.asarray(out["pallas"]["rgb"], int))
  assert (diff > 1).mean() <= 1e-3, (diff > 1).mean()


def test_bad_impl_is_refused():
  m = reference.load_model("cartpole-balance")
  with pytest.raises(ValueError, match="impl must be"):
    render.make_renderer(m, impl="cuda")
  for impl in ("pallas", "fused"):
    with pytest.raises(ValueError, match="cull=True needs impl='xla'"):
      render.make_renderer(m, impl=impl, cull=True)


@pytest.mark.parametrize("impl,kernel", [("pallas", "raytrace_nearest_hit"),
                                         ("fused", "render_fused")])
def test_env_render_impl_override(impl, kernel):
  """envs.make(render_impl=...) builds its renderer on the kernel and traces through it (the
  pixels themselves are compared above, renderer against renderer)."""
  from mjx_infopower import envs  # pylint: disable=g-import-not-at-top
  env = envs.make("cartpole-balance", render_impl=impl)
  assert env._renderer.impl == impl  # pylint: disable=protected-access
  jaxpr = str(jax.make_jaxpr(env.reset)(jax.random.PRNGKey(0)))
  assert kernel in jaxpr
  state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
  assert state.obs.shape == (64, 64, 3) and state.obs.dtype == jnp.uint8, state.obs
  with pytest.raises(ValueError, match="render_impl"):
    envs.make("cartpole-balance", render_impl="triton")


# Every primitive type, a checker-textured reflective floor, a spot and a directional light (both
# casting shadows), specular, emission, and a spatial tendon with a length limit (MuJoCo's limit
# colour when taut): each branch of render_fused's shading, in few primitives (the interpreter's
# compile time grows fast with their number: quadruped's 23 take ~3 min and 10 GB here).
_ALL_FEATURES = """
<mujoco>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".1 .2 .3" rgb2=".3 .4 .5" width="64"
             height="64" mark="edge" markrgb=".8 .8 .8"/>
    <material name="grid" texture="grid" texrepeat="2 2" texuniform="true" reflectance=".2"/>
    <material name="shiny" specular=".8" shininess=".5" rgba=".3 .3 .9 1"/>
    <material name="glow" emission=".3" rgba=".9 .9 .1 1"/>
  </asset>
  <worldbody>
    <light name="sun" directional="true" pos="0 0 3" dir=".2 .3 -1" castshadow="true"/>
    <light name="spot" pos="0 -1 3" dir="0 .3 -1" castshadow="true" cutoff="50" exponent="2"
           attenuation="1 .1 0"/>
    <geom type="plane" size="2 2 .1" material="grid"/>
    <geom type="plane" size="1 .6 10" pos="0 1.2 .6" euler="90 0 0" rgba=".6 .6 .6 1"/>
    <camera name="cam" pos="0 -2.2 1.4" xyaxes="1 0 0 0 .55 1"/>
    <site name="anchor" pos="0 0 1.3" size=".03"/>
    <body pos="0 0 .6">
      <freejoint/>
      <geom type="box" size=".2 .1 .15" rgba=".8 .2 .2 1"/>
      <geom type="cylinder" size=".08 .2" pos=".35 0 0" rgba=".2 .8 .2 1"/>
      <geom type="ellipsoid" size=".1 .15 .08" pos="-.35 0 0"/>
      <geom type="sphere" size=".07" pos="0 0 .25" material="shiny"/>
      <geom type="capsule" size=".04 .1" pos="0 .25 0" material="glow"/>
      <site name="hook" pos="0 0 .15" size=".02"/>
    </body>
  </worldbody>
  <tendon>
    <spatial name="rope" limited="true" range="0 .45" width=".015">
      <site site="anchor"/><site site="hook"/>
    </spatial>
  </tendon>
</mujoco>
"""


def _frames_agree(m, camera, n=2, seed=5, **kw):
  template, fields = posed_batch(m, n, seed=seed)
  out = {}
  for impl in ("xla", "fused"):
    r = render.make_renderer(m, camera=camera, impl=impl, cull=False, **kw)
    out[impl] = jax.jit(jax.vmap(lambda f, r=r: r.render(template.replace(**f))))(fields)
  seg_x, seg_f = np.asarray(out["xla"]["segmentation"]), np.asarray(out["fused"]["segmentation"])
  diff = np.abs(np.asarray(out["xla"]["rgb"], int) - np.asarray(out["fused"]["rgb"], int))
  return seg_x, seg_f, diff


def test_fused_renderer_matches_xla_every_feature():
  """Whole frames of the all-features model: same segmentation, RGB within 1 (float rounding:
  the kernel computes the hit point in the primitive's frame, the reference in the world's)."""
  m = mujoco.MjModel.from_xml_string(_ALL_FEATURES)
  seg_x, seg_f, diff = _frames_agree(m, camera=0)
  ids = set(np.unique(seg_x).tolist())
  assert len(ids) >= 7, ids          # floor, the five shapes, a site or the tendon, sky
  assert (seg_x != seg_f).mean() <= 1e-3, (seg_x != seg_f).mean()
  assert (diff > 1).mean() <= 1e-3, (diff > 1).mean()
  assert diff.mean() < 0.05, diff.mean()


@pytest.mark.parametrize("kw", [{}, {"shadows": False, "height": 40, "width": 48}])
def test_fused_renderer_matches_xla_walker(kw):
  """A task's frames (the DMC floor and skybox, the model's spot light; shadows on, or off at a
  size whose pixel count is no multiple of the kernel's block)."""
  m = reference.load_model("walker-walk")
  seg_x, seg_f, diff = _frames_agree(m, camera=reference.TASK_CAMERAS["walker"], **kw)
  assert len(np.unique(seg_x)) >= 4, np.unique(seg_x)
  assert (seg_x != seg_f).mean() <= 1e-3
  assert (diff > 1).mean() <= 1e-3, (diff > 1).mean()


def test_fused_kernel_unrolled_equals_rolled():
  """make_renderer(kernel_unroll=...): the whole-frame kernel with every primitive inlined (the
  GPU's default) and as rolled loops (the interpreter's) render the same frames."""
  m = reference.load_model("cartpole-balance")
  template, fields = posed_batch(m, 2, seed=3)
  frames = []
  for unroll in (True, False):
    r = render.make_renderer(m, camera=0, height=16, width=16, impl="fused", kernel_unroll=unroll)
    frames.append(jax.jit(jax.vmap(lambda f, r=r: r.render(template.replace(**f))))(fields))
  np.testing.assert_array_equal(frames[0]["segmentation"], frames[1]["segmentation"])
  np.testing.assert_array_equal(frames[0]["rgb"], frames[1]["rgb"])
  assert len(np.unique(np.asarray(frames[0]["segmentation"]))) >= 3
  with pytest.raises(ValueError, match="kernel_unroll"):
    render.make_renderer(m, impl="xla", kernel_unroll=False)
  from mjx_infopower import envs  # pylint: disable=g-import-not-at-top
  with pytest.raises(ValueError, match="kernel_unroll"):   # the env's option reaches the renderer
    envs.make("cartpole-balance", render_impl="xla", render_kernel_unroll=False)
  # with "auto" one config serves both backends: moot where it picks XLA (CPU), applied on a GPU
  assert render.make_renderer(m, kernel_unroll=False).impl == render.resolve_impl("auto")


def test_fused_kernel_inlines_small_scenes_only(monkeypatch):
  """render(unroll=None) on a GPU inlines the primitives of scenes up to UNROLL_MAX_PRIMITIVES
  (cartpole 5, cheetah 9) and rolls larger ones (quadruped 23, the all-features model 37), whose
  inlined kernels Triton did not compile in minutes; the interpreter always rolls."""
  seen, kernel = [], render_fused._kernel
  monkeypatch.setattr(render_fused, "_kernel",
                      lambda *refs, **kw: (seen.append(kw["unroll"]), kernel(*refs, **kw))[1])
  models = {"cartpole-balance": reference.load_model("cartpole-balance"),
            "cheetah-run": reference.load_model("cheetah-run"),
            "quadruped-walk": reference.load_model("quadruped-walk"),
            "all-features": mujoco.MjModel.from_xml_string(_ALL_FEATURES)}
  for name, want in (("cartpole-balance", True), ("cheetah-run", True),
                     ("quadruped-walk", False), ("all-features", False)):
    m = models[name]
    sc, lights = scene_lib.make_scene(m), scene_lib.make_lights(m)
    rays = renderer_lib.camera_rays(45.0, 16, 16)
    st = render_fused.make_static(sc, lights, rays, np.full(256, 0.01, np.float32),
                                  np.full(256, 50.0, np.float32), shadows=True, pixel_angle=0.01)
    assert render_fused.default_unroll(st, interpret=False) == want, name
    assert not render_fused.default_unroll(st, interpret=True), name
    prims = jax.ShapeDtypeStruct(((len(sc.type) + 1) * raytrace.STRIDE,), jnp.float32)
    light_xform = jax.ShapeDtypeStruct((lights.mode.shape[0], 6), jnp.float32)
    jax.eval_shape(lambda p, lx, st=st: render_fused.render(st, p, lx, interpret=False), prims,
                   light_xform)                     # traces the kernel as a GPU would build it
    assert seen[-1] is want, (name, seen)


@pytest.mark.parametrize("unroll", [True, False])
def test_fused_lowers_to_triton_for_cuda(unroll):
  """The vmapped whole-frame kernel (every op: gathers, asin, pow, the shadow loop) lowers
  through Pallas' Triton backend; the static arrays stay unbatched (no per-frame broadcast)."""
  pytest.importorskip("jax._src.pallas.triton.pallas_call_registration")
  m = mujoco.MjModel.from_xml_string(_ALL_FEATURES)
  sc, lights = scene_lib.make_scene(m), scene_lib.make_lights(m)
  rays = renderer_lib.camera_rays(45.0, 64, 64)
  st = render_fused.make_static(sc, lights, rays, np.full(4096, 0.01, np.float32),
                                np.full(4096, 50.0, np.float32), shadows=True, pixel_angle=0.01)
  n = len(sc.type)
  prims = jnp.zeros((3, (n + 1) * raytrace.STRIDE))
  light_xform = jnp.zeros((3, lights.mode.shape[0], 6))
  fn = jax.vmap(lambda p, lx: render_fused.render(st, p, lx, interpret=False, unroll=unroll))
  check = jax.export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")
  exported = jax.export.export(jax.jit(fn), platforms=["cuda"], disabled_checks=[check])(
      prims, light_xform)
  text = exported.mlir_module()
  assert text.count("xla.gpu.triton") == 1, text.count("xla.gpu.triton")
  assert "grid_x = 16 : i32, grid_y = 3 : i32" in text   # 4096 pixels / 256 per block, 3 frames
  assert "tensor<3x" + str(st.textures.size) not in text  # textures passed once, not per frame


def test_auto_impl_is_fused_on_gpu_only(monkeypatch):
  """impl="auto" (the default of make_renderer and envs.make): the XLA renderer here on the CPU,
  the whole-frame kernel on a GPU, the XLA renderer whenever culling or loops are asked for."""
  from mjx_infopower import envs  # pylint: disable=g-import-not-at-top
  m = reference.load_model("cartpole-balance")
  # as on the CPU (also when this file runs on a GPU, where the backend is really "gpu")
  monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
  assert render.make_renderer(m).impl == "xla"
  assert envs.make("cartpole-balance")._renderer.impl == "xla"  # pylint: disable=protected-access
  monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
  assert render.resolve_impl("auto") == "fused"
  assert render.resolve_impl("auto", cull=True) == "xla"
  assert render.resolve_impl("auto", loop=True) == "xla"
  assert render.resolve_impl("pallas") == "pallas"
  assert render.make_renderer(m).impl == "fused"
  assert envs.make("cartpole-balance")._renderer.impl == "fused"  # pylint: disable=protected-access


def test_fused_env_step_nested_vmap_lowers_for_cuda(monkeypatch):
  """The training program's shape of use: the default env (render_impl="auto" as on a GPU) step,
  physics + kernel render + compositing, vmapped over seeds and envs, lowers for CUDA with one
  Triton kernel and a 2-level batch grid."""
  pytest.importorskip("jax._src.pallas.triton.pallas_call_registration")
  from mjx_infopower import envs  # pylint: disable=g-import-not-at-top
  monkeypatch.setattr(jax, "default_backend", lambda: "gpu")   # traced as on a GPU: no interpreter
  env = envs.make("cartpole-balance", distractor="procedural")
  assert env._renderer.impl == "fused"  # pylint: disable=protected-access
  seeds, per_seed = 2, 3
  keys = jax.random.split(jax.random.PRNGKey(0), seeds * per_seed).reshape(seeds, per_seed, -1)
  state = jax.eval_shape(jax.vmap(jax.vmap(env.reset)), keys)
  action = jax.ShapeDtypeStruct((seeds, per_seed, env.action_size), jnp.float32)
  check = jax.export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")
  exported = jax.export.export(jax.jit(jax.vmap(jax.vmap(env.step))), platforms=["cuda"],
                               disabled_checks=[check])(state, action)
  text = exported.mlir_module()
  assert text.count("xla.gpu.triton") == 1, text.count("xla.gpu.triton")
  assert "grid_x = 16 : i32, grid_y = 3 : i32, grid_z = 2 : i32" in text, (
      [ln for ln in text.splitlines() if "grid_x" in ln][:2])
  out = exported.out_avals
  assert any(a.shape == (seeds, per_seed, 64, 64, 3) and a.dtype == jnp.uint8 for a in out), out


def test_training_iteration_lowers_for_cuda(monkeypatch):
  """The whole training iteration as a GPU runs it (traced as on a GPU: the fused render kernel,
  the seed-looped convs of conv_impl="auto", the shard_map over seeds) lowers for CUDA: Triton
  kernels in it, plain convs (no grouped form, feature_group_count 1), no collectives."""
  pytest.importorskip("jax._src.pallas.triton.pallas_call_registration")
  import re  # pylint: disable=g-import-not-at-top
  from mjx_infopower.agents import config as agents_config  # pylint: disable=g-import-not-at-top
  from mjx_infopower.train import config, program, sharding  # pylint: disable=g-import-not-at-top
  monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
  assert agents_config.resolve_conv_impl("auto") == "seedloop"
  cfg = config.load("debug", task="cartpole-balance_sparse", variant="infopower-nwj", seeds=2,
                    distractor="procedural")
  env, eval_env = program.make_env(cfg, "train"), program.make_env(cfg, "test")
  assert env._renderer.impl == "fused"  # pylint: disable=protected-access
  consts, init_fn, iteration_fn, _ = program.make_train_with_constants(
      cfg, env, eval_env, program.make_agent(cfg, env))
  mesh = sharding.make_mesh(cfg.seeds)
  init_v = sharding.jit_seeds_with_constants(init_fn, consts, mesh)
  state = jax.eval_shape(init_v, program.seed_keys(cfg), program.per_seed_hparams(cfg))
  it_v = sharding.jit_seeds_with_constants(iteration_fn, consts, mesh, donate=True)
  check = jax.export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")
  const_shapes = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), consts)
  text = jax.export.export(it_v._jitted, platforms=["cuda"], disabled_checks=[check])(  # pylint: disable=protected-access
      const_shapes, (state,)).mlir_module()
  assert text.count("xla.gpu.triton") >= 1
  groups = set(re.findall(r"feature_group_count = (\d+)", text))
  assert groups == {"1"}, groups
  found = re.findall(r"(all_gather|all_reduce|all_to_all|collective_permute|reduce_scatter)", text)
  assert not found, sorted(set(found))
