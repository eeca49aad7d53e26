"""Seeds sharded over 2 forced CPU devices give the per-seed results of the unsharded run
(in a subprocess: XLA_FLAGS must be set before jax starts), whole episodes and streaming envs; the replicated videos reuse the env's
buffer on its device; the compiled programs hold no collectives (each device runs its own seeds).

Integer / uint8 / bool leaves (replay frames, counters, RNG keys, first flags) are bitwise equal;
float leaves agree to ~1e-6 relative, not bitwise: XLA:CPU picks different matmul blockings for a
vmapped batch of 4 seeds than for 2 per device, which reorders float32 sums (measured worst
absolute difference on this fake program: 7.7e-7)."""
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SCRIPT = r"""
import jax, numpy as np
from mjx_infopower.train import config, program, sharding
from tests.test_train_fakes import FakeAgent, FakeEnv
assert len(jax.devices()) == 2, jax.devices()
cfg = config.load("debug", image_size=8, env_steps=60, episode_steps=0, prefill_episodes=2,
                  updates_per_iter=3, batch_size=2, seq_len=4, sim_points=5, seeds=4,
                  per_seed={"c0": [1.0, 2.0, 3.0, 4.0]}, **STREAMING)
phases = program.make_phases(cfg, FakeEnv(), FakeEnv(), FakeAgent())
init_fn, iteration_fn, eval_fn = phases["init"], phases["iteration"], phases["eval"]
keys, hp = program.seed_keys(cfg), program.per_seed_hparams(cfg)

def run(init, it, ev, keys, hp, wrap):
  s = init(keys, hp)
  if cfg.eval_in_stream:   # an evaluation in the stream across both iterations, then finished
    s = wrap(phases["eval_start"])(s)
  ms = []
  for _ in range(2):
    s, m = it(s)
    ms.append(m)
  if cfg.eval_in_stream:
    s, out = wrap(phases["eval_finish"])(wrap(phases["eval_drain"])(s))
    return jax.tree.map(np.asarray, (s, ms, out))
  return jax.tree.map(np.asarray, (s, ms, ev(s)))

plain = run(jax.jit(jax.vmap(init_fn)), jax.jit(jax.vmap(iteration_fn)), jax.jit(jax.vmap(eval_fn)), keys, hp,
            lambda f: jax.jit(jax.vmap(f)))
mesh = sharding.make_mesh(cfg.seeds)
assert mesh.devices.size == 2
sh = sharding.seed_sharding(mesh)
# The env's videos (an array on the default device) keep their buffer as device 0's replicated copy.
from jax.sharding import NamedSharding, PartitionSpec
video = jax.numpy.arange(24, dtype=jax.numpy.uint8).reshape(2, 12)
def through_host(*args):
  raise AssertionError("replicate copied a device array through the host")
host_put, sharding.put = sharding.put, through_host    # (on this CPU a host copy aliases anyway)
rep = sharding.replicate({"v": video}, mesh)["v"]
sharding.put = host_put
assert rep.sharding.is_equivalent_to(NamedSharding(mesh, PartitionSpec()), 2), rep.sharding
shards = {s.device: s.data for s in rep.addressable_shards}
assert set(shards) == set(jax.devices())
assert shards[video.devices().pop()].unsafe_buffer_pointer() == video.unsafe_buffer_pointer()
for data in shards.values():
  np.testing.assert_array_equal(data, video)
it = sharding.jit_seeds(iteration_fn, mesh, donate=True)
s0 = sharding.jit_seeds(init_fn, mesh)(sharding.put(keys, sh), sharding.put(hp, sh))
assert len(s0.replay.obs.sharding.device_set) == 2, s0.replay.obs.sharding
assert s0.replay.obs.addressable_shards[0].data.shape[0] == 2
sharded = run(lambda k, h: s0, it, sharding.jit_seeds(eval_fn, mesh), None, None,
              lambda f: sharding.jit_seeds(f, mesh))
flat_a, flat_b = jax.tree.leaves(plain), jax.tree.leaves(sharded)
assert len(flat_a) == len(flat_b)
worst = max(float(np.max(np.abs(a.astype(np.float64) - b.astype(np.float64)))) if a.size else 0.0
            for a, b in zip(flat_a, flat_b))
exact = all(np.array_equal(a, b) for a, b in zip(flat_a, flat_b))
ints_exact = all(np.array_equal(a, b) for a, b in zip(flat_a, flat_b) if a.dtype.kind in "uib")
print("EXACT", exact, "INTS_EXACT", ints_exact, "WORST", worst)
for a, b in zip(flat_a, flat_b):
  np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
assert ints_exact
# Each device runs its own seeds (shard_map): no collectives in the compiled programs, also with
# the ops that index the seed axis (the seed-looped conv), which plain jit partitioning split with
# all-to-alls and permutes.
import re
from mjx_infopower.agents import conv
def looped(x, w, b):
  return conv.seedloop_conv(x, w, b, (2, 2))
rng = np.random.default_rng(0)
xs = [rng.normal(size=s).astype(np.float32) for s in ((4, 3, 8, 8, 2), (4, 4, 4, 2, 5), (4, 5))]
looped_v = sharding.jit_seeds(looped, mesh)
args = sharding.put(tuple(xs), sh)
texts = {"iteration": it.lower(s0).compile().as_text(),
         "seedloop": looped_v.lower(*args).compile().as_text()}
for name, text in texts.items():
  found = re.findall(r"(all-gather|all-reduce|all-to-all|collective-permute|reduce-scatter)", text)
  assert not found, (name, sorted(set(found)))
np.testing.assert_allclose(np.asarray(looped_v(*args)), np.asarray(jax.jit(jax.vmap(looped))(*xs)),
                           rtol=1e-5, atol=1e-5)
print("NO_COLLECTIVES")
"""


# the streaming cases run with `make test-slow` (the same sharding of a bigger RunState)
STREAM = {"envs_per_seed": 2, "collect_steps": 4}


@pytest.mark.parametrize("streaming", [{}, pytest.param(STREAM, marks=pytest.mark.slow),
                                       pytest.param({**STREAM, "eval_in_stream": True}, marks=pytest.mark.slow)],
                         ids=["episodes", "streaming", "eval-in-stream"])
def test_sharded_equals_unsharded(streaming):
  env = {**os.environ, "PYTHONPATH": ROOT, "JAX_PLATFORMS": "cpu",
         "XLA_FLAGS": os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"}
  r = subprocess.run([sys.executable, "-c", f"STREAMING = {streaming!r}\n" + SCRIPT], cwd=ROOT,
                     env=env, capture_output=True, text=True, timeout=600)
  assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-4000:])
  assert "INTS_EXACT True" in r.stdout, r.stdout
  assert "NO_COLLECTIVES" in r.stdout, r.stdout
