"""Benchmark of the behavioural similarity metric: jitted, vmapped over seeds, per (n, Z) size.

  PYTHONPATH=. .venv/bin/python scripts/bench_similarity.py --n 64 256 --latent-dim 230 \
      --state-dim 9 --seeds 1 8 --repeats 5 --out results.json

Prints a table (compile seconds, milliseconds per call, and the agreement of the O(n^2) closed
form with the O(n^4) brute-force definition at n=6) and writes JSON. Runs on whatever device JAX
picks (CPU here; the GPU image for the lead's batch).
"""
from __future__ import annotations

import argparse
import itertools
import json
import time

import jax
import numpy as np

from mjx_infopower import outputs
from mjx_infopower.train import similarity


def brute_force(latents: np.ndarray, states: np.ndarray) -> float:
    """The paper's double sum over edge pairs with a Dirac vertex kernel (O(n^4)), c = diameter."""
    n = len(latents)
    pairs = list(itertools.combinations(range(n), 2))

    def weights(x):
        w = np.array([np.linalg.norm(x[u] - x[v]) for u, v in pairs])
        return w / w[w > 1e-6 * w.max()].min()

    wz, wg = weights(latents.astype(np.float64)), weights(states.astype(np.float64))
    c = max(wz.max(), wg.max())
    total = sum(max(0.0, c - abs(wz[i] - wg[j])) / c
                for i, (ui, vi) in enumerate(pairs) for j, (uj, vj) in enumerate(pairs)
                if (ui, vi) == (uj, vj) or (ui, vi) == (vj, uj))
    return total / len(pairs)


def bench(n: int, z: int, s: int, seeds: int, repeats: int) -> dict:
    rng = np.random.default_rng(0)
    lat = jax.device_put(rng.normal(size=(seeds, n, z)).astype(np.float32))
    st = jax.device_put(rng.normal(size=(seeds, n, s)).astype(np.float32))
    fn = jax.jit(jax.vmap(similarity.behavioural_similarity))
    t0 = time.perf_counter()
    fn(lat, st).block_until_ready()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(lat, st).block_until_ready()
        times.append(time.perf_counter() - t0)
    return {"n": n, "latent_dim": z, "state_dim": s, "seeds": seeds, "compile_s": compile_s,
            "ms_per_call": 1e3 * float(np.median(times)), "ms_per_seed": 1e3 * float(np.median(times)) / seeds}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, nargs="+", default=[64, 256], help="points per graph")
    p.add_argument("--latent-dim", type=int, default=230, help="Z (Dreamer features: 30 stoch + 200 deter)")
    p.add_argument("--state-dim", type=int, default=9, help="S (walker qpos: 9)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 8], help="vmapped batch sizes")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default="", help="write results JSON here")
    outputs.add_overwrite_flag(p)
    args = p.parse_args()
    outputs.check_new(p, args, args.out)

    rng = np.random.default_rng(1)
    lat, st = rng.normal(size=(6, 5)).astype(np.float32), rng.normal(size=(6, 3)).astype(np.float32)
    ref = brute_force(lat, st)
    got = float(similarity.behavioural_similarity(lat, st))
    rows = [bench(n, args.latent_dim, args.state_dim, b, args.repeats) for n in args.n for b in args.seeds]
    device = str(jax.devices()[0])
    print(f"device: {device}; closed form {got:.6f} vs brute force {ref:.6f} (n=6)")
    print(f"{'n':>6} {'Z':>5} {'S':>4} {'seeds':>6} {'compile s':>10} {'ms/call':>10} {'ms/seed':>10}")
    for r in rows:
        print(f"{r['n']:>6} {r['latent_dim']:>5} {r['state_dim']:>4} {r['seeds']:>6} "
              f"{r['compile_s']:>10.2f} {r['ms_per_call']:>10.2f} {r['ms_per_seed']:>10.2f}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"device": device, "jax": jax.__version__, "check": {"closed_form": got, "brute_force": ref},
                       "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
