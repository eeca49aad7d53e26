"""Benchmark: composited frames per second of `advance` + `composite`, batched on device, next
to the same compositing in NumPy one frame at a time (what host-side wrappers do today).

    python -m mjx_infopower.distractors.bench --batch 1 64 256 --out results.json

Prints a table and writes JSON. Inputs are a synthetic render (sky, floor, agent box), so this
measures only the distractor part of an env step; `scripts/bench_env.py` times whole steps.
"""
from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_infopower import distractors
from mjx_infopower import outputs


def _scene(size: int):
    rgb = np.full((size, size, 3), 90, np.uint8)
    seg = np.full((size, size), -1, np.int32)
    seg[size // 2:] = 0
    seg[size // 4: 3 * size // 4, size // 3: 2 * size // 3] = 1
    return rgb, seg


def bench_device(dist, batch: int, steps: int, repeats: int) -> float:
    """Composited frames/s of `steps` scanned (advance, composite) steps for `batch` envs."""
    rgb, seg = _scene(dist.image_size)
    seg_moved = np.roll(seg, dist.image_size // 8, axis=1)
    rgb = jnp.broadcast_to(jnp.asarray(rgb), (batch,) + rgb.shape)
    seg = jnp.broadcast_to(jnp.asarray(seg), (batch,) + seg.shape)
    seg_moved = jnp.broadcast_to(jnp.asarray(seg_moved), seg.shape)

    def per_env(dstate, rng, rgb, seg, seg_moved):
        def body(carry, xs):
            d, acc = carry
            key, i = xs
            d = dist.advance(d, key)
            # A frame that changes every step (as a render does): with the same rgb / seg every
            # step, XLA hoists the masks and the (256 - w) * rgb half of the blend out of the loop.
            odd = (i & 1).astype(bool)
            frame = rgb ^ odd.astype(jnp.uint8)
            mask = jnp.where(odd, seg_moved, seg)
            out = dist.composite(d, frame, mask, (0,))
            return (d, acc + out.astype(jnp.int32).sum()), None  # consume every pixel

        init = (dstate, jnp.zeros((), jnp.int32))
        xs = (jax.random.split(rng, steps), jnp.arange(steps, dtype=jnp.int32))
        return jax.lax.scan(body, init, xs)[0]

    run = jax.jit(jax.vmap(per_env))
    rngs = jax.random.split(jax.random.key(0), batch)
    dstate = jax.vmap(dist.init)(rngs)
    jax.block_until_ready(run(dstate, rngs, rgb, seg, seg_moved))  # compile
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(run(dstate, rngs, rgb, seg, seg_moved))
        best = min(best, time.perf_counter() - t)
    return batch * steps / best


def bench_numpy(dist, frames: int) -> float:
    """Frames/s of the same compositing done in NumPy, one frame at a time on the host."""
    rgb0, seg0 = _scene(dist.image_size)
    frames_in = [(rgb0, seg0), (rgb0 ^ 1, np.roll(seg0, dist.image_size // 8, axis=1))]  # as above
    videos = np.asarray(dist.videos)
    alpha = dist.ground_plane_alpha
    rng = np.random.default_rng(0)
    v, f = 0, 0
    t = time.perf_counter()
    for i in range(frames):
        if i % dist.switch_every == 0:
            v, f = rng.integers(videos.shape[0]), rng.integers(videos.shape[1])
        rgb, seg = frames_in[i & 1]
        bg = videos[v, f % videos.shape[1]]
        out = np.where((seg == -1)[..., None], bg, rgb)
        floor = (seg == 0)[..., None]
        blend = (alpha * rgb + (1 - alpha) * bg.astype(np.float32)).round().astype(np.uint8)
        out = np.where(floor, blend, out)
        f += 1
    return frames / (time.perf_counter() - t)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, nargs="+", default=[1, 64, 256])
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--num-videos", type=int, default=50)
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--steps", type=int, default=50, help="scanned agent steps per timed call")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--numpy-frames", type=int, default=2000)
    p.add_argument("--out", default=None, help="write results as JSON here")
    outputs.add_overwrite_flag(p)
    args = p.parse_args(argv)
    outputs.check_new(p, args, args.out)

    t = time.perf_counter()
    dist = distractors.make("procedural", image_size=args.image_size, num_videos=args.num_videos,
                            frames=args.frames, ground_plane_alpha=0.3)
    make_s = time.perf_counter() - t
    rows = [{"pipeline": "numpy (host, 1 frame at a time)", "batch": 1,
             "frames_per_s": bench_numpy(dist, args.numpy_frames)}]
    for b in args.batch:
        rows.append({"pipeline": f"jax {jax.default_backend()} jit(vmap(scan))", "batch": b,
                     "frames_per_s": bench_device(dist, b, args.steps, args.repeats)})
    print(f"distractor make: {make_s:.2f} s, videos {tuple(dist.videos.shape)}, device {jax.devices()[0]}")
    print(f"{'pipeline':40s} {'batch':>6s} {'frames/s':>14s}")
    for r in rows:
        print(f"{r['pipeline']:40s} {r['batch']:6d} {r['frames_per_s']:14,.0f}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"config": vars(args), "make_seconds": make_s, "device": str(jax.devices()[0]),
                       "machine": platform.processor() or platform.machine(), "rows": rows}, f, indent=2)
    return rows


if __name__ == "__main__":
    main()
