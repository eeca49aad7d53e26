"""Agent-behind-agent videos: pre-recorded motion of the task's own morphology.

The paper mixes in background videos showing "a pre-recorded motion of the same (or similar)
agent" one time in three (App. A.3, Fig. 6), and Table 3 uses only such videos with the agent
shifted sideways. We record them with our own env and renderer: `envs.make(task,
distractor=None)` rolled out under `jit(vmap(scan))` with smooth sinusoidal or random actions,
each frame `env.render(state)["rgb"]` (no distractor), so the background agent looks exactly
like the controlled one. Recording compiles the task's step and renderer once (tens of seconds on
CPU), so recordings are cached on disk, keyed by task, sizes, seeds and a hash of the envs and
render sources; grey conversion and the sideways shift are applied after loading, so "agent" and
"shifted-agent" share one cache entry.
"""
from __future__ import annotations

import hashlib
import os

import jax
import jax.numpy as jnp
import numpy as np

from mjx_infopower.distractors import cache, convert

ACTION_MODES = ("sinusoidal", "random", "mixed")


def _source_hash() -> str:
    """Hash of what the recordings depend on: the envs, render and kernels sources, MuJoCo's
    version (the models) and the backend (the GPU renders through kernels/), so a changed
    renderer, task or platform invalidates recordings."""
    import mujoco

    import mjx_infopower

    root = os.path.dirname(mjx_infopower.__file__)
    h = hashlib.sha256(f"mujoco {mujoco.__version__} backend {jax.default_backend()}".encode())
    for folder in (os.path.join(root, "envs"), os.path.join(root, "render"),
                   os.path.join(os.path.dirname(root), "kernels")):
        if not os.path.isdir(folder):
            continue
        for name in sorted(os.listdir(folder)):
            if name.endswith(".py"):
                with open(os.path.join(folder, name), "rb") as f:
                    h.update(name.encode() + f.read())
    return h.hexdigest()[:16]


def actions(rng, frames: int, action_size: int, mode: str) -> jax.Array:
    """float32 [F, A] in [-1, 1]: smooth sinusoids (random frequency, phase and amplitude per
    joint, like a gait), uniform random actions, or ("mixed") an even blend of the two."""
    k_f, k_p, k_a, k_u = jax.random.split(rng, 4)
    t = jnp.arange(frames, dtype=jnp.float32)[:, None]
    freq = jax.random.uniform(k_f, (action_size,), minval=0.02, maxval=0.12)  # cycles per step
    phase = jax.random.uniform(k_p, (action_size,), maxval=2 * jnp.pi)
    amp = jax.random.uniform(k_a, (action_size,), minval=0.5, maxval=1.0)
    sines = amp * jnp.sin(2 * jnp.pi * freq * t + phase)
    uniform = jax.random.uniform(k_u, (frames, action_size), minval=-1.0, maxval=1.0)
    if mode == "sinusoidal":
        return sines
    if mode == "random":
        return uniform
    return jnp.clip(0.7 * sines + 0.3 * uniform, -1.0, 1.0)


def record(env, keys, frames: int, mode: str = "mixed") -> np.ndarray:
    """uint8 [V, F, H, W, 3]: one rollout per key of `env` (envs API: reset/step/render,
    action_size), frame 0 the reset state, then one frame per agent step."""
    if mode not in ACTION_MODES:
        raise ValueError(f"unknown action mode {mode!r}; choose one of {ACTION_MODES}")

    def one(key):
        k_reset, k_act = jax.random.split(key)
        state = env.reset(k_reset)
        acts = actions(k_act, frames, env.action_size, mode)

        def body(state, action):
            state = env.step(state, action)
            return state, env.render(state)["rgb"]

        _, rgbs = jax.lax.scan(body, state, acts[: frames - 1])
        first = env.render(state)["rgb"][None]
        return jnp.concatenate([first, rgbs], axis=0)

    return np.asarray(jax.jit(jax.vmap(one))(keys), np.uint8)


def load(task: str, shifted: bool = False, size: int = 64, frames: int = 100,
         grayscale: bool = False, split: str = "train", seed: int = 0, num_videos: int = 6,
         test_fraction: float = 0.2, shift: float = 0.25, cache_dir: str | None = None,
         mode: str = "mixed", env=None) -> tuple[np.ndarray, list[str]]:
    """(uint8 [V, F, S, S, 3], names) of `split` of the task's recordings.

    Recording `i` is seeded by `fold_in(key(seed), i)`, so train and test use different keys.
    `shifted` moves video `i` sideways by `shift * S` pixels, to the right for even `i` and to
    the left for odd `i`, repeating the edge column (paper Table 3). `env` overrides
    `envs.make(task, image_size=size, distractor=None)` (tests pass a small fake).
    """
    if num_videos < 1:
        raise ValueError(f"num_agent_videos must be >= 1, got {num_videos}")
    if not 0.0 <= shift < 1.0:
        raise ValueError(f"agent_shift must be in [0, 1), got {shift}")
    if mode not in ACTION_MODES:
        raise ValueError(f"unknown action mode {mode!r}; choose one of {ACTION_MODES}")
    idx = convert.split_indices(num_videos, split, test_fraction, seed)
    if idx.size == 0:
        raise ValueError(f"split {split!r} of {num_videos} agent videos is empty (test_fraction={test_fraction})")
    digest = cache.key({"source": "agent", "task": task, "size": size, "frames": frames,
                        "seed": seed, "indices": idx.tolist(), "mode": mode,
                        "code": _source_hash() if env is None else f"custom-{type(env).__name__}"})

    def build():
        nonlocal env
        if env is None:
            from mjx_infopower import envs  # lazy: envs imports distractors

            env = envs.make(task, image_size=size, distractor=None)
        keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(jnp.asarray(idx))
        vids = record(env, keys, frames, mode)
        assert vids.shape == (len(idx), frames, size, size, 3), (vids.shape, (len(idx), frames, size, size, 3))
        return {"videos": vids}

    arrays, _ = cache.cached(cache.path_for(cache_dir, f"agent-{task}", digest), build)
    vids = arrays["videos"]
    if shifted:
        px = int(round(shift * size))
        vids = np.stack([convert.shift_sideways(v, px if i % 2 == 0 else -px) for v, i in zip(vids, idx)])
    if grayscale:
        vids = convert.to_grayscale(vids)
    names = [f"{'shifted-' if shifted else ''}agent-{task}-{seed}-{i}" for i in idx]
    return vids, names
