"""MuJoCo's own OpenGL renderer as the reference for ours: random states, reference frames, IoU.

Host-side helpers shared by tests/test_render.py and scripts/compare_render.py. Needs an OpenGL
context for `mujoco.Renderer` (set MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa before importing
mujoco on a headless machine).
"""

import os

import mujoco
import numpy as np

# Task family -> camera Dreamer used (camera 2 for quadruped, 0 otherwise).
TASK_CAMERAS = {"walker": 0, "cheetah": 0, "finger": 0, "hopper": 0, "ball_in_cup": 0,
                "cartpole": 0, "reacher": 0, "quadruped": 2}


def load_model(task: str) -> mujoco.MjModel:
  """Loads the MjModel of a task family or task name ("walker" or "walker-walk").

  Playground's DMC XMLs with their common assets, and dm_control's quadruped without terrain,
  rangefinders, walls or ball. Fallback for when `mjx_infopower.envs` is not importable.
  """
  family = task.split("-")[0]
  if family == "quadruped":
    from dm_control.suite import common as dm_common
    from dm_control.suite import quadruped
    xml = quadruped.make_model(floor_size=10, terrain=False, rangefinders=False,
                               walls_and_ball=False)
    return mujoco.MjModel.from_xml_string(xml, dm_common.ASSETS)
  from mujoco_playground._src.dm_control_suite import common
  path = os.path.join(os.path.dirname(common.__file__), "xmls", family + ".xml")
  if not os.path.exists(path):
    raise ValueError(f"render.reference: no XML for task {task!r} at {path}")
  with open(path) as f:
    return mujoco.MjModel.from_xml_string(f.read(), common.get_assets())


def random_states(m: mujoco.MjModel, n: int, seed: int = 0, rollout_steps: int = 20):
  """n (qpos, qvel) pairs: joints uniform in their ranges (hinges in [-pi, pi] when unlimited),
  free joints with a random orientation, then a short random-action rollout in MuJoCo."""
  rng = np.random.default_rng(seed)
  d = mujoco.MjData(m)
  out = []
  for _ in range(n):
    mujoco.mj_resetData(m, d)
    qpos = m.qpos0.copy()
    for j in range(m.njnt):
      a, typ = int(m.jnt_qposadr[j]), int(m.jnt_type[j])
      if typ == int(mujoco.mjtJoint.mjJNT_FREE):
        q = rng.normal(size=4)
        qpos[a + 3:a + 7] = q / np.linalg.norm(q)
        qpos[a + 2] = max(qpos[a + 2], 0.3) + rng.uniform(0.0, 0.3)
      elif typ in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
        if m.jnt_limited[j]:
          lo, hi = m.jnt_range[j]
          qpos[a] = rng.uniform(lo, hi)
        elif typ == int(mujoco.mjtJoint.mjJNT_HINGE):
          qpos[a] = rng.uniform(-np.pi, np.pi)
        else:
          qpos[a] = qpos[a] + rng.normal(scale=0.1)
      else:  # ball joint
        q = rng.normal(size=4)
        qpos[a:a + 4] = q / np.linalg.norm(q)
    d.qpos[:] = qpos
    for _ in range(rollout_steps):
      d.ctrl[:] = rng.uniform(-1, 1, m.nu) if m.nu else 0
      mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)
    out.append((d.qpos.copy(), d.qvel.copy()))
  return out


def reference_frames(m: mujoco.MjModel, states, camera: int, height: int = 64, width: int = 64):
  """MuJoCo's rgb uint8 [S,H,W,3] and segmentation int32 [S,H,W,2] (object id, object type)."""
  d = mujoco.MjData(m)
  rgbs, segs = [], []
  with mujoco.Renderer(m, height, width) as r:
    for qpos, qvel in states:
      d.qpos[:], d.qvel[:] = qpos, qvel
      mujoco.mj_forward(m, d)
      r.update_scene(d, camera=camera)
      r.disable_segmentation_rendering()
      rgbs.append(r.render().copy())
      r.enable_segmentation_rendering()
      segs.append(r.render().copy())
  return np.stack(rgbs), np.stack(segs)


def reference_silhouette(m: mujoco.MjModel, seg: np.ndarray) -> np.ndarray:
  """bool [..., H, W]: pixels MuJoCo shows as neither background nor a plane geom (the floor)."""
  objid, objtype = seg[..., 0], seg[..., 1]
  planes = np.array([i for i in range(m.ngeom) if m.geom_type[i] == mujoco.mjtGeom.mjGEOM_PLANE])
  is_geom = objtype == int(mujoco.mjtObj.mjOBJ_GEOM)
  floor = is_geom & np.isin(objid, planes)
  return (objid >= 0) & ~floor


def silhouette(segmentation: np.ndarray, floor_geom_ids) -> np.ndarray:
  """bool [..., H, W]: our pixels that are neither background (-1) nor a floor geom."""
  seg = np.asarray(segmentation)
  return (seg >= 0) & ~np.isin(seg, np.asarray(floor_geom_ids, np.int32))


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  """Per-image intersection over union of bool masks [S,H,W]; 1.0 where both are empty."""
  inter = np.sum(a & b, axis=(-2, -1))
  union = np.sum(a | b, axis=(-2, -1))
  return np.where(union > 0, inter / np.maximum(union, 1), 1.0)
