"""The agent update compiled for an NVIDIA GPU on a machine without one (XLA's deviceless AOT
compile), and its kernel launches counted by code region: the launch count of a GPU trace, offline.

At one seed the update is launch-bound (the thirty-sixth session's H100 trace: 5,594 kernels per
update, ~1.8 us each in the posterior scan), so the count is the figure to cut between device
calls. Needs jax's CUDA plugin in its own environment (no GPU, no driver):

    python3 -m venv /tmp/cuvenv && /tmp/cuvenv/bin/pip install "jax[cuda12]==$(python -c 'import jax; print(jax.__version__)')" flax optax
    JAX_SKIP_CUDA_CONSTRAINTS_CHECK=1 JAX_PLATFORMS=cpu PYTHONPATH=. /tmp/cuvenv/bin/python \\
        scripts/hlo_offline.py --seeds 0 --dtype bfloat16 --set scan_unroll=15 --out one.json

Writes the optimised HLO beside --out (`.hlo.txt`, readable by `profile_agent.py --hlo-kernels`)
and a JSON of the counts by region and of XLA's buffer assignment (argument / output / alias /
temp bytes: what the training program's compiled memory check reads on a GPU). The compile skips
autotuning (no device), so XLA's GEMM and conv algorithm picks may differ from a real GPU's; the
fusion decisions, and so the count, are the compiler's own. Checked against the thirty-sixth
session's real H100 HLO (8 seeds, bf16, seedloop, no unroll; GPU jax 0.11.2): docs/PERF_NOTES.md,
thirty-ninth session.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
from jax.experimental import topologies  # noqa: E402

from mjx_infopower import agents  # noqa: E402
from mjx_infopower import outputs  # noqa: E402
from mjx_infopower.agents import config as agents_config  # noqa: E402
from mjx_infopower.train import cli  # noqa: E402
from scripts.bench_agent import make_runner, random_batch  # noqa: E402
from scripts.profile_agent import hlo_kernels  # noqa: E402

# XLA's GpuTargetConfig of an H100 SXM (the lent card; values as its device query reports them)
H100 = """
gpu_device_info {
  threads_per_block_limit: 1024 threads_per_warp: 32 shared_memory_per_block: 49152
  shared_memory_per_core: 233472 threads_per_core_limit: 2048 core_count: 132 fpus_per_core: 128
  block_dim_limit_x: 2147483647 block_dim_limit_y: 65535 block_dim_limit_z: 65535
  memory_bandwidth: 3352320000000 l2_cache_size: 52428800 clock_rate_ghz: 1.98
  device_memory_size: 84929347584 shared_memory_per_block_optin: 232448
  cuda_compute_capability { major: 9 } registers_per_core_limit: 65536
  registers_per_block_limit: 65536
}
platform_name: "CUDA"
dnn_version_info { major: 9 minor: 7 }
runtime_version { major: 12 minor: 8 patch: 0 }
device_description_str: "NVIDIA H100 80GB HBM3"
"""


def on_h100():
  """`tree -> tree` of ShapeDtypeStructs (from arrays or shapes) placed on one deviceless H100:
  what `jit(...).lower` takes to compile for that card here."""
  topo = topologies.get_topology_desc(platform="cuda", target_config=H100, topology="1x1x1")
  rep = jax.sharding.NamedSharding(topologies.make_mesh(topo, (1,), ("x",)), jax.sharding.PartitionSpec())
  return lambda t: jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=rep), t)


def compile_update(variant, seeds, dtype, overrides, batch=50, length=50, image=64, action_size=6):
  """Optimised HLO text of one (vmapped when seeds > 0) agent update, compiled for the H100."""
  on_gpu = on_h100()
  agent = agents.make(variant, (image, image, 3), action_size, compute_dtype=dtype, **overrides)
  run, init = make_runner(agent, seeds, 1)
  keys = jax.random.split(jax.random.PRNGKey(0), seeds) if seeds else jax.random.PRNGKey(0)
  ts = jax.eval_shape(init, keys)
  b = jax.eval_shape(lambda k: random_batch(k, seeds, batch, length, image, action_size),
                     jax.random.PRNGKey(1))
  exe = run.lower(on_gpu(ts), on_gpu(b), on_gpu(keys)).compile()
  return exe.as_text(), memory_bytes(exe)


def memory_bytes(exe) -> dict:
  """XLA's buffer assignment of the compiled update (`memory_analysis()`, bytes): what
  `train/memory.py`'s compiled check reads on a real GPU."""
  ma = exe.memory_analysis()
  return {k: int(getattr(ma, f"{k}_size_in_bytes")) for k in ("argument", "output", "alias", "temp")}


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--variant", default="infopower-nwj")
  p.add_argument("--seeds", type=int, default=0, help="0 = one seed without vmap")
  p.add_argument("--dtype", default="bfloat16")
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="AgentConfig override, value parsed as JSON (e.g. --set scan_unroll=15)")
  p.add_argument("--out", default="hlo_offline.json")
  outputs.add_overwrite_flag(p)
  args = p.parse_args(argv)
  hlo_path = os.path.splitext(args.out)[0] + ".hlo.txt"
  outputs.check_new(p, args, args.out, hlo_path)
  overrides = cli.parse_overrides(args.set)
  agents_config._gpu = lambda: True   # the "auto" choices (conv_impl, alignments) as a GPU makes them
  t0 = time.perf_counter()
  text, mem = compile_update(args.variant, args.seeds, args.dtype, overrides)
  compile_s = time.perf_counter() - t0
  with open(hlo_path, "w") as f:
    f.write(text)
  kernels = hlo_kernels(text)
  total = sum(kernels.values())
  print(f"{args.variant} seeds={args.seeds} {args.dtype} {overrides}: {total} kernel launches per "
        f"update (H100 target, compiled here in {compile_s:.0f} s, jax {jax.__version__})")
  for r, k in kernels.items():
    print(f"  {r:14s} {k:7d}")
  print("  memory (GiB): " + ", ".join(f"{k} {v / 1024 ** 3:.3f}" for k, v in mem.items()))
  with open(args.out, "w") as f:
    json.dump({"variant": args.variant, "seeds": args.seeds, "dtype": args.dtype,
               "overrides": overrides, "jax": jax.__version__, "target": "H100 (deviceless)",
               "kernels": total, "by_region": kernels, "compile_s": compile_s, "memory_bytes": mem},
              f, indent=1)


if __name__ == "__main__":
  main()
