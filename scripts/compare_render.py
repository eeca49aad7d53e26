"""Side-by-side images of our JAX renderer and MuJoCo's OpenGL renderer, and their silhouette IoU.

    MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa PYTHONPATH=. .venv/bin/python scripts/compare_render.py \
        --task walker-walk --out compare.png --states 6 --size 64

Rows of the PNG, one column per random state: MuJoCo rgb, ours rgb, MuJoCo segmentation, ours
segmentation, silhouette disagreement (red: only MuJoCo, blue: only ours). Prints the IoU table and
writes it as JSON with --json.
"""

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import cv2  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from mjx_infopower import outputs  # noqa: E402
from mjx_infopower import render  # noqa: E402
from mjx_infopower.render import reference  # noqa: E402


def task_model(task):
  """(mj_model, camera) from mjx_infopower.envs when it has the task, else our own loader."""
  try:
    from mjx_infopower import envs
    if task in getattr(envs, "TASKS", {}):
      env = envs.make(task)
      return env.mj_model, env.camera
  except Exception as e:  # noqa: BLE001 -- envs is optional here; say why it was not used
    print(f"note: mjx_infopower.envs.make({task!r}) failed ({type(e).__name__}: {e}); "
          "using render.reference.load_model")
  return reference.load_model(task), reference.TASK_CAMERAS[task.split("-")[0]]


def ours(m, camera, states, size, shadows=True):
  """Our frames for the states, batched with vmap: rgb [S,H,W,3], segmentation [S,H,W]."""
  renderer = render.make_renderer(m, camera=camera, height=size, width=size, shadows=shadows)
  mx = mjx.put_model(m, impl="jax")
  dx = mjx.make_data(mx)
  qpos = np.stack([s[0] for s in states]).astype(np.float32)
  qvel = np.stack([s[1] for s in states]).astype(np.float32)

  @jax.jit
  @jax.vmap
  def fn(qp, qv):
    d = mjx.forward(mx, dx.replace(qpos=qp, qvel=qv))
    return renderer.render(d)

  out = fn(qpos, qvel)
  return np.asarray(out["rgb"]), np.asarray(out["segmentation"]), renderer


def _seg_colors(ids, ngeom_plus):
  rng = np.random.default_rng(1)
  lut = rng.integers(40, 255, size=(ngeom_plus + 1, 3)).astype(np.uint8)
  lut[0] = 0
  return lut[np.clip(ids + 1, 0, ngeom_plus)]


def compare(task, n_states, size, seed=0, shadows=True):
  m, camera = task_model(task)
  states = reference.random_states(m, n_states, seed=seed)
  ref_rgb, ref_seg = reference.reference_frames(m, states, camera, size, size)
  our_rgb, our_seg, renderer = ours(m, camera, states, size, shadows)
  a = reference.reference_silhouette(m, ref_seg)
  b = reference.silhouette(our_seg, renderer.floor_geom_ids)
  ious = reference.iou(a, b)
  n_ids = m.ngeom + m.nsite + 1
  # MuJoCo's labels in our convention: geoms as is, sites as ngeom + id, other objects -1
  ref_ids = np.where(ref_seg[..., 1] == 5, ref_seg[..., 0],
                     np.where(ref_seg[..., 1] == 6, m.ngeom + ref_seg[..., 0], -1))
  diff = np.zeros(a.shape + (3,), np.uint8)
  diff[a & ~b] = (255, 0, 0)
  diff[b & ~a] = (0, 0, 255)
  diff[a & b] = (200, 200, 200)
  rows = [ref_rgb, our_rgb, _seg_colors(ref_ids, n_ids), _seg_colors(our_seg, n_ids), diff]
  grid = np.concatenate([np.concatenate(list(r), axis=1) for r in rows], axis=0)
  return grid, ious, np.abs(ref_rgb.astype(float) - our_rgb.astype(float)).mean()


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--task", default="walker-walk")
  p.add_argument("--out", default="compare.png")
  p.add_argument("--states", type=int, default=6)
  p.add_argument("--size", type=int, default=64)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--scale", type=int, default=4, help="nearest-neighbour upscaling of the PNG")
  p.add_argument("--no-shadows", action="store_true")
  p.add_argument("--json", default=None, help="write {task, iou_mean, iou, rgb_mae} here")
  outputs.add_overwrite_flag(p)
  args = p.parse_args()
  outputs.check_new(p, args, args.out, args.json)
  grid, ious, mae = compare(args.task, args.states, args.size, args.seed, not args.no_shadows)
  big = cv2.resize(grid, None, fx=args.scale, fy=args.scale, interpolation=cv2.INTER_NEAREST)
  cv2.imwrite(args.out, big[..., ::-1])
  print(f"{'task':<24}{'states':>8}{'IoU mean':>10}{'IoU min':>10}{'RGB MAE':>10}")
  print(f"{args.task:<24}{len(ious):>8}{ious.mean():>10.3f}{ious.min():>10.3f}{mae:>10.1f}")
  print(f"wrote {args.out}")
  if args.json:
    with open(args.json, "w") as f:
      json.dump({"task": args.task, "iou_mean": float(ious.mean()), "iou": ious.tolist(),
                 "rgb_mae": float(mae)}, f, indent=1)


if __name__ == "__main__":
  main()
