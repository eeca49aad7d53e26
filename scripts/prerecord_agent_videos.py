"""Records the agent-behind-agent videos of the natural distractor setting here (the CPU) and
files them, gzipped, under the disk-cache keys of another backend (default: the GPU), so a
lent-GPU benchmark call does not spend device time recording them (quadruped: ~45-70 s a task
there, compiles mostly). For timing only: the videos are this machine's renders, not the GPU
kernels' (same shapes and dtype; pixels differ by rounding), which is why the cache keys the
backend (distractors/agent.py). Carry the folder; gpu_prelude.sh unpacks it and points
MJX_INFOPOWER_CACHE there.

    python scripts/prerecord_agent_videos.py --tasks quadruped-walk,cheetah-run --out .gpu_cache
"""
import argparse
import gzip
import os
import shutil
import sys
import tempfile
import time


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--tasks", default="cartpole-balance_sparse,walker-walk,cheetah-run,quadruped-walk")
  p.add_argument("--backend", default="gpu", help="the backend whose cache keys the files get")
  p.add_argument("--out", default=".gpu_cache")
  args = p.parse_args(argv)
  import jax
  from mjx_infopower import envs
  from mjx_infopower.distractors import agent
  os.makedirs(args.out, exist_ok=True)
  here = jax.default_backend()
  with tempfile.TemporaryDirectory() as tmp:
    os.environ["MJX_INFOPOWER_CACHE"] = tmp
    real_hash, real_backend = agent._source_hash, jax.default_backend

    def keyed_hash():  # the cache key names args.backend; everything else runs here
      jax.default_backend = lambda: args.backend
      try:
        return real_hash()
      finally:
        jax.default_backend = real_backend

    agent._source_hash = keyed_hash
    try:
      for task in [t for t in args.tasks.split(",") if t]:
        t0 = time.perf_counter()
        envs.make(task, distractor="natural")  # the natural setting's agent videos, as bench_env
        print(f"{task}: recorded on {here} in {time.perf_counter() - t0:.1f}s", flush=True)
    finally:
      agent._source_hash = real_hash
    for name in sorted(os.listdir(tmp)):
      if name.startswith("agent-"):
        with open(os.path.join(tmp, name), "rb") as src, gzip.open(os.path.join(args.out, name + ".gz"), "wb") as dst:
          shutil.copyfileobj(src, dst)
        print(f"wrote {os.path.join(args.out, name + '.gz')}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
