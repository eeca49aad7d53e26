"""The agent API end to end at tiny sizes (16x16 images, debug networks, B=4, T=8): every variant
inits, updates and acts; updates lower the loss; lambda moves the right way; no NaN at uint8
extremes; vmap over seeds equals separate runs; bf16 compute matches f32 within tolerance."""

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_infopower import agents
from mjx_infopower.agents import behavior, networks, rssm, world_model
from tests import script_module

OBS, A, B, T = (16, 16, 3), 2, 4, 8


# XLA's backend optimisation off: CPU compiles take about half as long; results are the same.
_FAST = {"xla_backend_optimization_level": 0}


def fast_jit(fn):
  """jax.jit(fn), compiled per argument shapes with _FAST options (falls back to plain jit)."""
  cache, jitted = {}, jax.jit(fn)

  def call(*args):
    leaves, tree = jax.tree.flatten(args)
    key = (tree, tuple((np.shape(x), jnp.result_type(x)) for x in leaves))
    if key not in cache:
      lowered = jitted.lower(*args)
      try:
        cache[key] = lowered.compile(_FAST)
      except Exception:  # an XLA without that option: compile normally
        cache[key] = lowered.compile()
    return cache[key](*args)
  return call


@functools.lru_cache(maxsize=None)
def compiled(variant="infopower-nwj", dtype="float32", **overrides):
  """(agent, jitted update, jitted act(..., explore)) shared by the tests: each compiles once."""
  agent = agents.make(variant, OBS, A, compute_dtype=dtype, **agents.DEBUG_OVERRIDES, **overrides)
  acts = {e: fast_jit(functools.partial(agent.act, explore=e)) for e in (False, True)}
  act = lambda *args, explore: acts[explore](*args)
  return agent, fast_jit(agent.update), act


def make_batch(seed=0, obs=None, reward=None):
  k_obs, k_act, k_rew = jax.random.split(jax.random.PRNGKey(seed), 3)
  first = jnp.zeros((B, T), bool).at[:, 0].set(True).at[1, 5].set(True)   # one episode boundary
  action = jax.random.uniform(k_act, (B, T, A), minval=-1.0, maxval=1.0)
  action = jnp.where(first[..., None], 0.0, action)
  if obs is None:
    obs = jax.random.randint(k_obs, (B, T) + OBS, 0, 256).astype(jnp.uint8)
  else:
    obs = jnp.full((B, T) + OBS, obs, jnp.uint8)
  if reward is None:
    reward = jax.random.normal(k_rew, (B, T))
  reward = jnp.where(first, 0.0, jnp.broadcast_to(jnp.asarray(reward, jnp.float32), (B, T)))
  return {"obs": obs, "action": action, "reward": reward, "first": first}


def all_finite(tree):
  return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree))


OBS_METRIC = {"nwj": "loss/nwj", "nce": "loss/nce", "ba": "loss/recon"}


# infopower-nce (c-dreamer's bound + infopower-nwj's empowerment), nongenerative-dreamer
# (infopower-nwj's bound, c-dreamer's lack of empowerment) and infopower-nwj-nopolicy
# (infopower-nwj's model, c-dreamer's bonus-free behaviour) combine the others' parts: `make test-slow`.
COMBINED_VARIANTS = ("infopower-nce", "nongenerative-dreamer", "infopower-nwj-nopolicy")


@pytest.mark.parametrize("variant", [pytest.param(v, marks=pytest.mark.slow) if v in COMBINED_VARIANTS else v
                                     for v in sorted(agents.VARIANTS)])
def test_every_variant_inits_updates_acts(variant):
  agent, update, act = compiled(variant)
  cfg = agent.config
  ts = agent.init(jax.random.PRNGKey(0))
  batch = make_batch()
  ts2, m = update(ts, batch, jax.random.PRNGKey(1))
  assert all_finite(m) and all_finite(ts2.params), {k: float(v) for k, v in m.items()}
  assert int(ts2.step) == 1
  for key in ("loss/model", "loss/kl", "loss/reward", "dual/lambda", "loss/actor", "loss/value"):
    assert key in m, (key, sorted(m))
  if cfg.obs_bound != "none":
    assert OBS_METRIC[cfg.obs_bound] in m, sorted(m)
  assert ("loss/inverse" in m) == cfg.empowerment_repr
  assert ("behavior/empowerment" in m) == cfg.empowerment_policy
  if not cfg.dual:
    assert float(m["dual/lambda"]) == 1.0
  else:   # C is far below c0 = 1000 at init: lambda takes a projected step up (to its cap)
    assert float(m["constraint/C"]) < cfg.c0
    want = min(cfg.lambda_max, cfg.lambda_init - cfg.dual_lr * (float(m["constraint/C"]) - cfg.c0))
    assert float(m["dual/lambda"]) == pytest.approx(want, rel=1e-5)
  # Params changed everywhere they should.
  for k in ("model", "actor", "value"):
    diff = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), ts.params[k], ts2.params[k])
    assert max(jax.tree.leaves(diff)) > 0, k
  carry, action = act(ts2.params, agent.init_carry(), batch["obs"][0, 0], jnp.zeros(A), True,
                      jax.random.PRNGKey(2), explore=True)
  assert action.shape == (A,) and bool(jnp.all(jnp.abs(action) <= 1.0)), action
  assert carry["deter"].shape == (cfg.deter,) and carry["stoch"].shape == (cfg.stoch,)
  feats = agent.latents(ts2.params, batch)
  assert feats.shape == (B, T, agent.feature_size) and all_finite(feats), feats.shape


def test_act_explore_and_mode():
  agent, update, act = compiled()
  ts = agent.init(jax.random.PRNGKey(0))
  obs = make_batch()["obs"][0, 0]
  carry = agent.init_carry()
  run = lambda seed, explore: act(ts.params, carry, obs, jnp.zeros(A), True,
                                  jax.random.PRNGKey(seed), explore=explore)[1]
  np.testing.assert_array_equal(run(0, False), run(1, False))       # mode: no randomness
  a0, a1 = run(0, True), run(1, True)
  assert not np.allclose(a0, a1) and bool(jnp.all(jnp.abs(a0) <= 1.0))
  # `first` resets the carry: a used carry and a fresh one give the same action on a first step.
  used, _ = act(ts.params, carry, obs, jnp.ones(A), False, jax.random.PRNGKey(3), explore=False)
  np.testing.assert_allclose(
      act(ts.params, used, obs, jnp.ones(A), True, jax.random.PRNGKey(4), explore=False)[1],
      run(0, False), rtol=1e-5, atol=1e-6)


def test_latents_match_stepwise_posterior():
  """The training scan (hoisted projections, prior after the scan) computes the same posterior
  as the one-step obs_step that `act` uses, episode resets included."""
  agent, update, _ = compiled()
  ts = agent.init(jax.random.PRNGKey(0))
  ts, _ = update(ts, make_batch(), jax.random.PRNGKey(1))
  batch = make_batch(seed=2)
  feats = agent.latents(ts.params, batch)
  nets, p = agent.nets, ts.params["model"]
  step = fast_jit(lambda state, action, obs, first: nets.rssm.apply(
      p["rssm"], *rssm.reset_where(first, state, action, agent.init_carry()),
      nets.encoder.apply(p["encoder"], obs), jnp.zeros((2, agent.config.stoch)),
      method=rssm.RSSM.obs_step)[0])
  b = 1   # the sequence with an episode start at t = 5
  state = agent.init_carry()
  for t in range(T):
    state = step(state, batch["action"][b, t], batch["obs"][b, t], batch["first"][b, t])
    np.testing.assert_allclose(rssm.feature(state), feats[b, t], rtol=1e-4, atol=1e-5)


def test_updates_lower_loss_on_fixed_batch():
  agent, update, _ = compiled()
  batch = make_batch(seed=3)
  ts = agent.init(jax.random.PRNGKey(0))
  # Hold lambda near 1 by setting c0 to about the initial C (c0 is a traced leaf: no recompile),
  # and score the Lagrangian at lambda = 1 before and after, with the same noise.
  _, m0 = update(ts, batch, jax.random.PRNGKey(0))
  ts = ts.replace(c0=m0["constraint/C"])
  loss_fn = fast_jit(lambda p, lam, c0: world_model.model_loss(
      agent.nets, agent.config, p["model"], p["actor"], batch, lam, c0, jax.random.PRNGKey(9))[0])
  before = float(loss_fn(ts.params, 1.0, ts.c0))
  key = jax.random.PRNGKey(5)
  for _ in range(40):
    key, k = jax.random.split(key)
    ts, m = update(ts, batch, k)
  after = float(loss_fn(ts.params, 1.0, ts.c0))
  assert after < before - 0.5, (before, after)
  assert 0.5 < float(ts.lam) < 1.5, float(ts.lam)
  assert float(m["loss/value"]) < float(m0["loss/value"]) or float(m["loss/value"]) < 1.0


def test_dual_step_moves_lambda_the_right_way():
  agent, update, _ = compiled()
  ts = agent.init(jax.random.PRNGKey(0))
  batch = make_batch()
  # start below the cap (lambda_max = 1 = lambda_init by default) so a rise can show
  ts = ts.replace(lam=jnp.float32(0.5))
  violated, _ = update(ts.replace(c0=jnp.float32(1e4)), batch, jax.random.PRNGKey(1))
  met, _ = update(ts.replace(c0=jnp.float32(-1e4)), batch, jax.random.PRNGKey(1))
  slightly, _ = update(ts.replace(c0=jnp.float32(-500.0), lam=jnp.float32(0.8)), batch,
                       jax.random.PRNGKey(1))
  assert float(violated.lam) > float(ts.lam)       # C < c0: lambda rises
  assert float(met.lam) == 0.0                     # C >> c0: lambda falls, projected onto >= 0
  assert 0.0 < float(slightly.lam) < 0.8           # C > c0 by a few hundred nats: falls a little


@pytest.mark.parametrize("pixel", [0, 255])
def test_no_nan_at_uint8_extremes_and_zero_rewards(pixel):
  agent, update, _ = compiled()
  ts = agent.init(jax.random.PRNGKey(0))
  batch = make_batch(obs=pixel, reward=0.0)
  key = jax.random.PRNGKey(1)
  for _ in range(3):
    key, k = jax.random.split(key)
    ts, m = update(ts, batch, k)
    assert all_finite(m), {k: float(v) for k, v in m.items()}
  assert all_finite(ts.params) and all_finite(ts.opt_state)


@pytest.mark.parametrize("conv_impl", ["auto", "seedloop"])   # the CPU's default, the GPU's
def test_vmap_over_seeds_equals_separate_runs(conv_impl):
  agent, update, _ = compiled(conv_impl=conv_impl)
  batch = make_batch()
  seeds = jnp.arange(3)
  init_keys = jax.vmap(jax.random.PRNGKey)(seeds)
  upd_keys = jax.vmap(lambda s: jax.random.PRNGKey(s + 10))(seeds)
  ts_v = fast_jit(jax.vmap(agent.init))(init_keys)
  ts_v, m_v = fast_jit(jax.vmap(agent.update, in_axes=(0, None, 0)))(ts_v, batch, upd_keys)
  for i in range(3):
    ts_i, m_i = update(agent.init(init_keys[i]), batch, upd_keys[i])
    for a, b in zip(jax.tree.leaves(ts_i), jax.tree.leaves(jax.tree.map(lambda x: x[i], ts_v))):
      np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-4, atol=2e-5)
    for k in m_i:
      np.testing.assert_allclose(float(m_i[k]), float(m_v[k][i]), rtol=2e-4, atol=2e-4, err_msg=k)


def test_bfloat16_compute_matches_float32():
  """Same params (f32 in both), fresh random inputs: losses of one update agree within 1% + 0.01
  (bf16 keeps ~3 significant digits; at these sizes the largest gap seen is 0.1%, loss/value)."""
  f32, up32, _ = compiled()
  b16, up16, _ = compiled(dtype="bfloat16")
  ts = f32.init(jax.random.PRNGKey(7))
  ts16 = b16.init(jax.random.PRNGKey(7))
  for a, b in zip(jax.tree.leaves(ts.params), jax.tree.leaves(ts16.params)):
    assert a.dtype == b.dtype == jnp.float32
    np.testing.assert_array_equal(a, b)
  batch = make_batch(seed=11)
  _, m32 = up32(ts, batch, jax.random.PRNGKey(8))
  _, m16 = up16(ts16, batch, jax.random.PRNGKey(8))
  keys = ("loss/nwj", "loss/kl", "loss/reward", "loss/inverse", "constraint/C", "loss/actor",
          "loss/value", "behavior/reward")
  assert any(float(m16[k]) != float(m32[k]) for k in keys), "bf16 run identical to f32"
  for k in keys:
    tol = 0.01 * abs(float(m32[k])) + 0.01
    assert abs(float(m16[k]) - float(m32[k])) <= tol, (k, float(m32[k]), float(m16[k]))


def test_padded_mlps_equal_the_unpadded_ones():
  """dense_align's fast path (networks.PaddedDense) against plain nn.Dense on fresh random inputs:
  the same param tree from one key, the same outputs and gradients (params and input) to float
  summation order, under vmap over 3 seeds' params, in f32 and bf16; agents.make wires it to
  every MLP (the actor and the Gaussian heads build theirs from the same MLP)."""
  x = jax.random.normal(jax.random.PRNGKey(3), (5, 7, 23))   # odd widths: 23 -> 30 -> 5
  keys = jax.random.split(jax.random.PRNGKey(4), 3)
  for dtype, tol in ((jnp.float32, 1e-5), (jnp.bfloat16, 2e-2)):
    plain, padded = (networks.MLP(5, units=30, layers=3, dtype=dtype, align=a) for a in (0, 16))

    def run(params, x, module):
      loss = lambda p, x: jnp.sum(jnp.sin(module.apply(p, x)))
      return (jax.vmap(module.apply, (0, None))(params, x),
              jax.vmap(jax.grad(loss, argnums=(0, 1)), (0, None))(params, x))

    params = jax.jit(jax.vmap(lambda k: plain.init(k, x)))(keys)
    params_padded = jax.jit(jax.vmap(lambda k: padded.init(k, x)))(keys)
    assert jax.tree.structure(params) == jax.tree.structure(params_padded)
    for a, b in zip(jax.tree.leaves(params_padded), jax.tree.leaves(params)):
      np.testing.assert_array_equal(a, b)
    got = fast_jit(functools.partial(run, module=padded))(params, x)
    want = fast_jit(functools.partial(run, module=plain))(params, x)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
      assert g.shape == w.shape and g.dtype == w.dtype
      assert float(jnp.max(jnp.abs(g - w))) <= tol * (float(jnp.max(jnp.abs(w))) + 1e-6), (g.shape, dtype)
  nets = world_model.build(agents.VARIANTS["infopower-nwj"].replace(
      dense_align=64, conv_in_align=8, **agents.DEBUG_OVERRIDES), OBS, A)
  assert all(m.align == 64 for m in (nets.reward, nets.inverse, nets.actor, nets.value))
  assert nets.encoder.in_align == 8   # its values: tests/test_conv.py (seedloop, in_align=8)
  with pytest.raises(ValueError, match="dense_align must be >= 0"):
    agents.AgentConfig(dense_align=-2)
  with pytest.raises(ValueError, match="conv_in_align must be >= 0"):
    agents.AgentConfig(conv_in_align=-2)


def _batched_dots(jaxpr):
  """dot_general equations with batch dimensions, recursively (weight_grad's row blocks)."""
  from tests.test_scan_grads import count_dots
  return count_dots(jaxpr, lambda eqn, inside: bool(eqn.params["dimension_numbers"][1][0]))


def test_weight_grad_row_blocks_equal_one_gemm():
  """dw_chunks' fast path (networks.weight_grad: X^T G as row blocks' batched GEMM, summed)
  against one GEMM on fresh random inputs, also under vmap; the block count is the largest
  divisor of the rows <= chunks (worked by hand); an MLP with dw_chunks has the same outputs and
  gradients as without, in f32 and bf16, and its backward holds the batched GEMMs."""
  assert [networks.row_blocks(r, c) for r, c in
          ((35000, 16), (60, 7), (60, 8), (7, 4), (12, 5), (3, 64), (1, 4))] == [14, 6, 6, 1, 4, 3, 1]
  kx, kg = jax.random.split(jax.random.PRNGKey(31))
  x, g = jax.random.normal(kx, (3, 5, 12, 9)), jax.random.normal(kg, (3, 5, 12, 11))   # 60 rows
  want = jnp.einsum("smi,smj->sij", x.reshape(3, 60, 9), g.reshape(3, 60, 11),
                    precision="highest")
  for c in (1, 3, 4, 7, 64):
    got = jax.jit(jax.vmap(lambda a, b: networks.weight_grad(a, b, c)))(x, g)
    assert got.shape == (3, 9, 11) and got.dtype == jnp.float32
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5, err_msg=str(c))
  xin = jax.random.normal(jax.random.PRNGKey(32), (5, 8, 23))   # 40 rows: 4 blocks of 10
  for dtype, tol in ((jnp.float32, 1e-5), (jnp.bfloat16, 2e-2)):
    one, split = (networks.MLP(5, units=30, layers=3, dtype=dtype, align=16, dw_chunks=c)
                  for c in (1, 4))
    params = one.init(jax.random.PRNGKey(33), xin)
    grad = lambda m: jax.grad(lambda p, v: jnp.sum(jnp.sin(m.apply(p, v))), argnums=(0, 1))
    ref, got = (fast_jit(grad(m))(params, xin) for m in (one, split))
    for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(got)):
      assert a.shape == b.shape and a.dtype == b.dtype
      assert float(jnp.max(jnp.abs(a - b))) <= tol * (float(jnp.max(jnp.abs(a))) + 1e-6), dtype
    np.testing.assert_array_equal(one.apply(params, xin), split.apply(params, xin))
    dots = {m: _batched_dots(jax.make_jaxpr(grad(m))(params, xin).jaxpr) for m in (one, split)}
    assert dots[one] == 0 and dots[split] == 4, dots   # one per layer's kernel gradient
  with pytest.raises(ValueError, match="dw_chunks must be >= 1"):
    agents.AgentConfig(dw_chunks=0)


def _behavior_grads(agent, params, start, w):
  loss = lambda ap, vp: behavior.behavior_loss(agent.nets, agent.config, ap, vp, params["model"],
                                               start, w, jax.random.PRNGKey(23))
  return jax.grad(loss, argnums=(0, 1), has_aux=True)(params["actor"], params["value"])


def _compare_behavior_paths(fast, ref, seed, differ=()):
  """fast's and ref's behaviour gradients (actor, value) and metrics on fresh random params and
  start states, vmapped over 2 seeds: equal to float summation order (the metrics in `differ`
  aside), both networks' gradients nonzero, and fewer FLOPs compiled for fast."""
  ts = jax.vmap(fast.init)(jax.random.split(jax.random.PRNGKey(seed), 2))
  start = rssm.zero_state(fast.config.deter, fast.config.stoch, (2, 6))
  start = jax.tree.map(lambda x: x + jax.random.normal(jax.random.PRNGKey(seed + 1), x.shape), start)
  run = {a: jax.vmap(functools.partial(_behavior_grads, a)) for a in (fast, ref)}
  (g_fast, m_fast), (g_ref, m_ref) = (fast_jit(run[a])(ts.params, start, ts.emp_weight) for a in (fast, ref))
  for (path, x), y in zip(jax.tree_util.tree_flatten_with_path(g_ref)[0], jax.tree.leaves(g_fast)):
    err = float(jnp.max(jnp.abs(x - y))) / (float(jnp.max(jnp.abs(x))) + 1e-12)
    assert err < 1e-5, (jax.tree_util.keystr(path), err)
  assert m_ref.keys() == m_fast.keys() and set(differ) <= m_ref.keys()
  for k in m_ref.keys() - set(differ):
    np.testing.assert_allclose(m_ref[k], m_fast[k], rtol=1e-5, atol=1e-7, err_msg=k)
  # not vacuous: both networks get gradients, through the value net's input (the actor's) too
  for g in g_ref:
    assert min(float(jnp.max(jnp.abs(x))) for x in jax.tree.leaves(g)) > 1e-8
  # fewer FLOPs once compiled (for value_once XLA drops the half of each pullback that is not
  # returned; before that, the custom VJP's jaxpr holds both pullbacks whole)
  def flops(a):
    cost = jax.jit(run[a]).lower(ts.params, start, ts.emp_weight).compile(_FAST).cost_analysis()
    return float((cost[0] if isinstance(cost, (list, tuple)) else cost)["flops"])
  f = {a: flops(a) for a in (fast, ref)}
  assert f[fast] < f[ref], f
  return m_fast, m_ref


def test_value_once_equals_two_forwards():
  """value_once's fast path (one forward of the value net read two ways, a custom VJP routing each
  gradient: behavior.actor_and_critic_view) against Dreamer's two forwards (value_once=False) on
  fresh random params and start states, under vmap over 2 seeds: the same losses and metrics and
  the same actor and value gradients to float summation order, with fewer matmuls."""
  fast = agents.make("infopower-nwj", OBS, A, **agents.DEBUG_OVERRIDES)
  ref = agents.make("infopower-nwj", OBS, A, value_once=False, **agents.DEBUG_OVERRIDES)
  assert fast.config.value_once and agents.AgentConfig().value_once   # the default
  _compare_behavior_paths(fast, ref, 21)


@pytest.mark.parametrize("variant", ["infopower-nwj", "dreamer"])   # with and without the bonus
def test_trim_last_reward_equals_untrimmed(variant):
  """trim_last_reward (the reward head and the empowerment bonus on imagined states 1..H-1, the
  ones the lambda-returns read) against the heads on all H states (trim_last_reward=False): the
  same loss and gradients to float summation order on fresh random inputs, fewer FLOPs; only
  behavior/reward and behavior/empowerment change, now the means over H-1 states."""
  fast = agents.make(variant, OBS, A, **agents.DEBUG_OVERRIDES)
  ref = agents.make(variant, OBS, A, trim_last_reward=False, **agents.DEBUG_OVERRIDES)
  assert fast.config.trim_last_reward and agents.AgentConfig().trim_last_reward   # the default
  differ = ["behavior/reward"] + ["behavior/empowerment"] * fast.config.empowerment_policy
  m_fast, m_ref = _compare_behavior_paths(fast, ref, 31, differ=differ)
  for k in differ:   # the means over H-1 states, not H
    assert not np.allclose(m_fast[k], m_ref[k], rtol=1e-4), k
  assert ("behavior/empowerment" in m_fast) == fast.config.empowerment_policy


@pytest.mark.parametrize("scale", [0.01, 100.0])   # below and above the clip at 1
def test_clip_by_global_norm_equals_optax(scale):
  """The agent's clipping (one concatenated reduction for the norm) on a fresh random tree: equal
  to optax's on f32 leaves, and to the exact (f64) clip with a bf16 leaf in the tree too (optax
  squares a bf16 leaf in bf16, ~2e-5 off); the same (empty) optimiser state, so the Adam chain's
  checkpoints keep their layout."""
  from mjx_infopower.agents import agent as agent_lib
  import optax
  keys = jax.random.split(jax.random.PRNGKey(int(scale)), 4)
  f32 = {"a": scale * jax.random.normal(keys[0], (7, 5)), "b": [scale * jax.random.normal(keys[1], (3,))],
         "c": scale * jax.random.normal(keys[3], ())}
  mixed = {**f32, "d": (scale * jax.random.normal(keys[2], (2, 4, 3))).astype(jnp.bfloat16)}
  ours, ref = agent_lib.clip_by_global_norm(1.0), optax.clip_by_global_norm(1.0)
  assert jax.tree.structure(ours.init(mixed)) == jax.tree.structure(ref.init(mixed))
  out, ref_out = ours.update(f32, ours.init(f32))[0], ref.update(f32, ref.init(f32))[0]
  assert jax.tree.structure(out) == jax.tree.structure(ref_out)
  for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(ref_out)):
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-8)
  exact = np.sqrt(sum(np.sum(np.asarray(x, np.float64) ** 2) for x in jax.tree.leaves(mixed)))
  np.testing.assert_allclose(jnp.sqrt(agent_lib.squared_norm(mixed)), exact, rtol=1e-6)
  out = ours.update(mixed, ours.init(mixed))[0]
  for a, x in zip(jax.tree.leaves(out), jax.tree.leaves(mixed)):
    assert a.dtype == x.dtype
    want = np.asarray(x, np.float64) * min(1.0, 1.0 / exact)
    np.testing.assert_allclose(np.asarray(a, np.float64), want, rtol=1e-2 if a.dtype == jnp.bfloat16 else 1e-5)
  cfg = agents.AgentConfig()
  assert (jax.tree.structure(agent_lib._optimizer(1e-3, cfg).init(mixed))
          == jax.tree.structure(optax.chain(optax.clip_by_global_norm(1.0), optax.adam(1e-3)).init(mixed)))


def test_bad_inputs_raise_clear_errors():
  agent, _, _ = compiled()
  ts = agent.init(jax.random.PRNGKey(0))
  batch = make_batch()
  with pytest.raises(ValueError, match="obs.*dtype"):
    agent.update(ts, dict(batch, obs=batch["obs"].astype(jnp.float32)), jax.random.PRNGKey(0))
  with pytest.raises(ValueError, match="action.*shape"):
    agent.update(ts, dict(batch, action=batch["action"][..., :1]), jax.random.PRNGKey(0))
  with pytest.raises(ValueError, match="missing"):
    agent.update(ts, {"obs": batch["obs"]}, jax.random.PRNGKey(0))
  with pytest.raises(KeyError, match="unknown agent variant"):
    agents.make("infopower-xyz", OBS, A)
  with pytest.raises(TypeError, match="unknown AgentConfig fields"):
    agents.make("dreamer", OBS, A, hiden=3)
  with pytest.raises(TypeError, match=r"AgentConfig.deter must be int, got 'abc'"):
    agents.AgentConfig().replace(deter="abc")
  with pytest.raises(TypeError, match=r"AgentConfig.dual must be bool, got 0"):
    agents.AgentConfig().replace(dual=0)
  assert agents.AgentConfig().replace(free_nats=2, deter=np.int64(8)).free_nats == 2.0
  with pytest.raises(ValueError, match="too small"):
    agents.make("infopower-nwj", (16, 16, 3), A)   # paper's 4-conv encoder needs >= 46 px
  with pytest.raises(ValueError, match="obs_bound"):
    agents.AgentConfig(obs_bound="mine")
  with pytest.raises(ValueError, match="nwj_shift must be finite"):
    agents.AgentConfig(nwj_shift=float("nan"))
  with pytest.raises(ValueError, match=r"horizon must be >= 2 \(the returns"):
    agents.AgentConfig(horizon=1)   # no state would have a return: a NaN actor loss


def test_options_a_variant_ignores_warn():
  with pytest.warns(UserWarning, match=r"critic_baseline_layers=2 has no effect.*'nce'.*no gradient"):
    agents.VARIANTS["infopower-nce"].replace(critic_baseline_layers=2)
  with pytest.warns(UserWarning, match=r"critic_baseline_layers=2 has no effect.*'ba'.*no critic"):
    agents.VARIANTS["dreamer"].replace(critic_baseline_layers=2)
  with pytest.warns(UserWarning, match=r"negative_window=3 has no effect.*'none'"):
    agents.VARIANTS["inverse-only"].replace(negative_window=3)
  with pytest.warns(UserWarning, match=r"nwj_shift=1.0 has no effect.*'nce'"):
    agents.VARIANTS["infopower-nce"].replace(nwj_shift=1.0)
  with warnings.catch_warnings():
    warnings.simplefilter("error")   # the variants that use them stay silent
    agents.VARIANTS["infopower-nwj"].replace(critic_baseline_layers=2, negative_window=3, nwj_shift=1.0)
    agents.VARIANTS["infopower-nce"].replace(negative_window=3)
    agents.VARIANTS["c-dreamer"].replace(negative_window=3)


def test_nwj_shift_reaches_the_bound(monkeypatch):
  """The model loss hands NWJ the critic's scores + nwj_shift: with the bound replaced by the mean
  of its input, the shifted run's loss/nwj is the plain one's + 1 (same params, batch, key)."""
  monkeypatch.setattr(world_model.bounds, "nwj", lambda scores, exclude=None: jnp.mean(scores))
  batch = make_batch()
  out = []
  for shift in (0.0, 1.0):
    agent = agents.make("infopower-nwj", OBS, A, nwj_shift=shift, **agents.DEBUG_OVERRIDES)
    ts = agent.init(jax.random.PRNGKey(0))
    _, (_, m, _) = jax.jit(functools.partial(world_model.model_loss, agent.nets, agent.config))(
        ts.params["model"], ts.params["actor"], batch, ts.lam, ts.c0, jax.random.PRNGKey(3))
    out.append(float(m["loss/nwj"]))
  assert out[1] - out[0] == pytest.approx(1.0, abs=1e-5), out


def test_kl_above_free_nats_marks_the_updates_whose_kl_trains():
  """loss/kl_above_free_nats is 1 exactly when the batch's mean KL exceeds the free nats (the KL
  term's gradient is on), so an iteration's mean is the share of its updates that train the
  posterior and the prior; the same params and batch on either side of the threshold."""
  batch = make_batch()
  kls = []
  for free in (0.0, 1e6):
    agent = agents.make("infopower-nwj", OBS, A, free_nats=free, **agents.DEBUG_OVERRIDES)
    ts = agent.init(jax.random.PRNGKey(0))
    grad, (_, m, _) = jax.jit(jax.grad(functools.partial(
        world_model.model_loss, agent.nets, agent.config), has_aux=True))(
            ts.params["model"], ts.params["actor"], batch, ts.lam, ts.c0, jax.random.PRNGKey(3))
    assert float(m["loss/kl_above_free_nats"]) == (1.0 if free == 0.0 else 0.0), free
    kls.append(float(m["loss/kl"]))
    if free:   # below the free nats the prior head gets no gradient at all (Dreamer's form)
      prior = {k: grad["rssm"]["params"][k] for k in ("img_hidden", "img_stats")}   # its head
      assert all(float(jnp.abs(g).max()) == 0.0 for g in jax.tree.leaves(prior)), "prior trained"
  assert kls[0] == kls[1] > 0.0


def test_variants_match_the_paper_defaults():
  cfg = agents.VARIANTS["infopower-nwj"]
  assert cfg.encoder_channels == (32, 64, 128, 256) and cfg.encoder_kernel == 4
  assert (cfg.deter, cfg.stoch, cfg.units, cfg.layers, cfg.critic_dim) == (200, 30, 300, 3, 200)
  assert (cfg.horizon, cfg.lambda_, cfg.discount, cfg.c0) == (15, 0.95, 0.99, 1000.0)
  assert (cfg.model_lr, cfg.actor_lr, cfg.value_lr, cfg.grad_clip) == (6e-4, 8e-5, 8e-5, 100.0)
  assert set(agents.VARIANTS) == {"infopower-nwj", "infopower-nce", "infopower-nwj-nopolicy",
                                  "dreamer", "c-dreamer", "nongenerative-dreamer", "inverse-only"}
  assert agents.VARIANTS["dreamer"].obs_bound == "ba"
  assert agents.VARIANTS["inverse-only"].obs_bound == "none"
  assert not agents.VARIANTS["infopower-nwj-nopolicy"].empowerment_policy
  assert agents.VARIANTS["infopower-nwj-nopolicy"].empowerment_repr


def test_inverse_head_fixed_unit_std_and_learned_std():
  """Default inverse model: unit std, mean only (A outputs), so log q(a | z', z) <= -A/2 log(2 pi)
  per step whatever the inputs; inverse_std=0 learns the std (2A outputs), floored at
  inverse_min_std."""
  from mjx_infopower.agents import empowerment
  x = jax.random.normal(jax.random.PRNGKey(0), (64, 10))
  action = jax.random.uniform(jax.random.PRNGKey(1), (64, A), minval=-1, maxval=1)
  fixed = networks.GaussianHead(A, units=8, layers=1, tanh_mean=True, fixed_std=1.0)
  params = fixed.init(jax.random.PRNGKey(2), x)
  mean, std = fixed.apply(params, x)
  assert mean.shape == std.shape == (64, A) and bool(jnp.all(std == 1.0))
  kernels = [p for p in jax.tree.leaves(params) if p.ndim == 2]
  assert kernels[-1].shape[-1] == A                      # no std outputs
  log_q = empowerment.inverse_log_prob(fixed, params, x[:, :5], x[:, 5:], action)
  assert float(jnp.max(log_q)) <= -0.5 * A * np.log(2 * np.pi) + 1e-6
  learned = networks.GaussianHead(A, units=8, layers=1, min_std=0.05, tanh_mean=True)
  lp = learned.init(jax.random.PRNGKey(2), x)
  assert [p for p in jax.tree.leaves(lp) if p.ndim == 2][-1].shape[-1] == 2 * A
  _, std = learned.apply(lp, x)
  assert bool(jnp.all(std >= 0.05))
  assert agents.VARIANTS["infopower-nwj"].inverse_std == 1.0
  with pytest.raises(ValueError, match="inverse_std"):
    agents.AgentConfig(inverse_std=-1.0)


def test_model_gradient_ignores_the_actor_and_policy_bonus_forms():
  """The entropy term of C is a constant of the world model: its gradient must not depend on the
  actor's parameters (a path through the actor's input features once moved the representation to
  where the actor happened to be random). And the imagined bonus is log q alone by default, minus
  log pi with policy_entropy: the two differ by exactly the policy entropy estimate."""
  agent = agents.make("infopower-nwj", OBS, A, **agents.DEBUG_OVERRIDES)
  ts = agent.init(jax.random.PRNGKey(0))
  other_actor = agent.init(jax.random.PRNGKey(7)).params["actor"]
  batch = make_batch()

  def grad(actor_params):
    g = jax.grad(lambda m: world_model.model_loss(agent.nets, agent.config, m, actor_params, batch,
                                                  ts.lam, ts.c0, jax.random.PRNGKey(3))[0])
    return g(ts.params["model"])
  g1, g2 = jax.jit(grad)(ts.params["actor"]), jax.jit(grad)(other_actor)
  jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7), g1, g2)

  start = rssm.zero_state(agent.config.deter, agent.config.stoch, (6,))
  start = jax.tree.map(lambda x: x + 0.1 * jax.random.normal(jax.random.PRNGKey(4), x.shape), start)
  mets = {}
  for ent in (False, True):
    # untrimmed: the bonus then averages over the same H actions as behavior/entropy
    a = agents.make("infopower-nwj", OBS, A, policy_entropy=ent, trim_last_reward=False,
                    **agents.DEBUG_OVERRIDES)
    assert a.config.policy_entropy == ent
    _, mets[ent] = behavior.behavior_loss(a.nets, a.config, ts.params["actor"], ts.params["value"],
                                          ts.params["model"], start, ts.emp_weight,
                                          jax.random.PRNGKey(5))
  assert agents.VARIANTS["infopower-nwj"].policy_entropy is False
  np.testing.assert_allclose(mets[True]["behavior/empowerment"] - mets[False]["behavior/empowerment"],
                             mets[False]["behavior/entropy"], rtol=1e-4, atol=1e-5)
  assert abs(float(mets[False]["behavior/entropy"])) > 1e-3   # the check above is not 0 == 0


def test_empowerment_center_shifts_the_bonus_by_a_constant_and_keeps_the_actor_gradient():
  """empowerment_center subtracts log q's fixed-std normaliser from the imagined bonus. Worked by
  hand: A = 6 unit-std dimensions give -6 * 0.5 * log(2 pi) = -5.5136, log q at a perfect
  prediction. A constant added to every imagined reward adds a constant to the lambda-returns,
  so the actor's gradient is unchanged while the value net's targets (and gradient) move."""
  from mjx_infopower.agents import dists, empowerment
  np.testing.assert_allclose(empowerment.log_normalizer(6, 1.0), -5.513631, rtol=1e-6)
  mean = jax.random.normal(jax.random.PRNGKey(1), (3, A))
  np.testing.assert_allclose(dists.gaussian_log_prob(mean, mean, jnp.full_like(mean, 0.5)),
                             np.full(3, empowerment.log_normalizer(A, 0.5)), rtol=1e-6)
  with pytest.raises(ValueError, match="fixed inverse_std"):
    agents.AgentConfig(empowerment_center=True, inverse_std=0.0)
  with pytest.warns(UserWarning, match="empowerment_center has no effect"):
    agents.AgentConfig(empowerment_center=True, empowerment_policy=False)
  assert agents.VARIANTS["infopower-nwj"].empowerment_center is True          # the default
  assert agents.VARIANTS["infopower-nce"].empowerment_center is True
  assert agents.VARIANTS["infopower-nwj-nopolicy"].empowerment_center is False  # nothing to centre

  base = agents.make("infopower-nwj", OBS, A, **agents.DEBUG_OVERRIDES)
  ts = base.init(jax.random.PRNGKey(0))
  start = rssm.zero_state(base.config.deter, base.config.stoch, (6,))
  start = jax.tree.map(lambda x: x + 0.1 * jax.random.normal(jax.random.PRNGKey(4), x.shape), start)
  out = {}
  for center in (False, True):
    a = agents.make("infopower-nwj", OBS, A, empowerment_center=center, **agents.DEBUG_OVERRIDES)
    fn = jax.grad(behavior.behavior_loss, argnums=(2, 3), has_aux=True)
    out[center] = jax.jit(lambda ap, vp, m, s, w: fn(a.nets, a.config, ap, vp, m, s, w,
                                                     jax.random.PRNGKey(5)))(
        ts.params["actor"], ts.params["value"], ts.params["model"], start, ts.emp_weight)
  (g_actor0, g_value0), m0 = out[False]
  (g_actor1, g_value1), m1 = out[True]
  np.testing.assert_allclose(m1["behavior/empowerment"] - m0["behavior/empowerment"],
                             -empowerment.log_normalizer(A, 1.0), rtol=1e-5)
  assert float(m1["behavior/empowerment"]) <= 0.0
  jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-6), g_actor0, g_actor1)
  diff = max(float(jnp.max(jnp.abs(x - y))) for x, y in
             zip(jax.tree.leaves(g_value0), jax.tree.leaves(g_value1)))
  assert diff > 1e-3, diff   # the value targets moved: the check above is not vacuous


def test_inverse_features_stoch_sees_only_the_stochastic_state():
  """inverse_features="stoch": the inverse model's input is [s_t, s_{t-1}] (2 x stoch wide), the
  deterministic state (a function of a_{t-1}) is not in it, and an update stays finite."""
  from mjx_infopower.agents import empowerment
  with pytest.raises(ValueError, match="inverse_features"):
    agents.AgentConfig(inverse_features="deter")
  states = rssm.zero_state(5, 3, (2,))
  states = jax.tree.map(lambda x: jax.random.normal(jax.random.PRNGKey(2), x.shape), states)
  np.testing.assert_array_equal(empowerment.inverse_input("stoch", states), states["stoch"])
  np.testing.assert_array_equal(empowerment.inverse_input("full", states), rssm.feature(states))
  a = agents.make("infopower-nwj", OBS, A, inverse_features="stoch", **agents.DEBUG_OVERRIDES)
  ts = a.init(jax.random.PRNGKey(0))
  kernel = ts.params["model"]["inverse"]["params"]["MLP_0"]["Dense_0"]["kernel"]
  assert kernel.shape[0] == 2 * a.config.stoch, kernel.shape
  ts2, m = jax.jit(a.update)(ts, make_batch(), jax.random.PRNGKey(1))
  assert all(np.isfinite(float(v)) for v in m.values()), m
  assert float(m["loss/inverse"]) < 0.0


def test_actions_align_with_the_latents_they_lead_into():
  """batch["action"][t] is the action taken *before* o_t (the paper's a_{t-1} for z_t): it moves
  z_t onwards, not the earlier latents; at an episode start it is ignored altogether (the latent
  restarts and the inverse term skips the transition into a new episode)."""
  agent = agents.make("infopower-nwj", OBS, A, **agents.DEBUG_OVERRIDES)
  ts = agent.init(jax.random.PRNGKey(0))
  batch = make_batch()

  @jax.jit
  def loss(b):
    _, (post, metrics, _) = world_model.model_loss(agent.nets, agent.config, ts.params["model"],
                                                   ts.params["actor"], b, ts.lam, ts.c0,
                                                   jax.random.PRNGKey(3))
    return rssm.feature(post), metrics
  feat, m = loss(batch)
  for b, t in ((1, 5), (2, 0)):                          # first frames (make_batch's boundaries)
    _, m2 = loss({**batch, "action": batch["action"].at[b, t].set(0.9)})
    for k in m:
      assert float(m2[k]) == float(m[k]), (b, t, k)
  feat2, m2 = loss({**batch, "action": batch["action"].at[0, 3].set(-0.9)})
  moved = np.asarray(jnp.abs(feat2 - feat)[0].max(-1))
  assert (moved[:3] == 0).all() and (moved[3:] > 0).all(), moved
  assert float(m2["loss/inverse"]) != float(m["loss/inverse"])


def test_probe_open_loop_one_step_is_the_prior_of_the_next_step():
  """scripts/probe_repr.py's open-loop latents at K = 1 are, for row t, the prior at t + 1 that
  the training scan computes (its deter, and its mean as the state), so the recorded actions line
  up with the steps they lead into. At K = 2 an action at step a moves row a - 2 (it is the
  second of the two actions that row rolls) and no earlier row."""
  probe_repr = script_module.load("probe_repr")
  agent = agents.make("infopower-nwj", OBS, A, **agents.DEBUG_OVERRIDES)
  ts = agent.init(jax.random.PRNGKey(0))
  batch = make_batch()
  batch = {**batch, "first": jnp.zeros((B, T), bool).at[:, 0].set(True)}   # no reset inside
  embed = agent.nets.encoder.apply(ts.params["model"]["encoder"], batch["obs"])
  post, prior = rssm.observe(agent.nets.rssm, ts.params["model"]["rssm"], embed, batch["action"],
                             batch["first"], jax.random.PRNGKey(0), sample=False)
  lat = probe_repr.open_loop_latents(agent, ts.params, batch, (1, 2))
  np.testing.assert_allclose(lat[0], agent.latents(ts.params, batch), rtol=1e-5, atol=1e-6)
  expected = rssm.feature({"stoch": prior["mean"][:, 1:], "deter": post["deter"][:, 1:]})
  assert lat[1].shape == (B, T - 1, expected.shape[-1]) and lat[2].shape[1] == T - 2
  np.testing.assert_allclose(lat[1], expected, rtol=1e-5, atol=1e-6)
  two = lat[2]                                                                 # [B, T - 2, D]
  for a in (3, 5):
    changed = {**batch, "action": batch["action"].at[0, a].set(0.9)}
    diff = np.abs(np.asarray(probe_repr.open_loop_latents(agent, ts.params, changed, (2,))[2] - two))
    rows = diff[0].max(-1) > 0
    assert rows[a - 2] and not rows[:a - 2].any(), (a, rows)


def test_hoisted_scan_grads_equal_the_per_step_ones():
  """hoist_scan_grads (agents/scan_grads.py) takes the scanned Dense layers' weight gradients as
  one GEMM over the stacked steps: the world model's gradient (through `observe`) and the
  actor's and value net's (through `imagine`) must equal the plain scans' on fresh random inputs
  to float summation order, and the losses exactly (bf16 and vmap: tests/test_scan_grads.py).
  The hoisted agent also pads its MLPs (dense_align; the actor's PaddedDense layers hoisted inside
  `imagine`), as the two fast paths run together on a GPU."""
  plain = agents.make("infopower-nwj", OBS, A, **agents.DEBUG_OVERRIDES)
  hoisted = agents.make("infopower-nwj", OBS, A, hoist_scan_grads=True, dense_align=16,
                        **agents.DEBUG_OVERRIDES)
  chunked = agents.make("infopower-nwj", OBS, A, hoist_scan_grads=True, dense_align=16,
                        dw_chunks=4, **agents.DEBUG_OVERRIDES)   # + dW as row blocks (both sites)
  ts = plain.init(jax.random.PRNGKey(11))
  batch = make_batch(seed=12)
  start = rssm.zero_state(plain.config.deter, plain.config.stoch, (6,))
  start = jax.tree.map(lambda x: x + 0.3 * jax.random.normal(jax.random.PRNGKey(13), x.shape),
                       start)

  def grads(a, params):
    model = jax.grad(lambda m: world_model.model_loss(a.nets, a.config, m, params["actor"],
                                                      batch, ts.lam, ts.c0,
                                                      jax.random.PRNGKey(14)), has_aux=True)
    beh = jax.grad(lambda ap, vp: behavior.behavior_loss(a.nets, a.config, ap, vp,
                                                         params["model"], start, ts.emp_weight,
                                                         jax.random.PRNGKey(15)),
                   argnums=(0, 1), has_aux=True)
    return model(params["model"]), beh(params["actor"], params["value"])
  ref = fast_jit(lambda p: grads(plain, p))(ts.params)
  got = fast_jit(lambda p: grads(hoisted, p))(ts.params)
  from tests.test_scan_grads import _dots_in_scans   # fewer matmuls inside the backward scans
  dots = {a: _dots_in_scans(jax.make_jaxpr(lambda p: grads(a, p))(ts.params).jaxpr)
          for a in (plain, hoisted)}
  assert dots[hoisted] < dots[plain], dots
  # dw_chunks: the hoisted dWs after the scans and the heads' (outside them) as batched GEMMs
  batched = {a: _batched_dots(jax.make_jaxpr(lambda p: grads(a, p))(ts.params).jaxpr)
             for a in (hoisted, chunked)}
  assert batched[hoisted] == 0 and batched[chunked] > 0, batched
  for (g_ref, m_ref), (g_got, m_got) in zip(ref + ref, got + fast_jit(lambda p: grads(chunked, p))(ts.params)):
    for (path, x), y in zip(jax.tree_util.tree_flatten_with_path(g_ref)[0], jax.tree.leaves(g_got)):
      err = float(jnp.max(jnp.abs(x - y))) / (float(jnp.max(jnp.abs(x))) + 1e-12)
      assert err < 1e-4, (jax.tree_util.keystr(path), err)
    jax.tree.map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6), m_ref, m_got)
  # not vacuous: the scanned layers' gradients are there (and, above, the hoisted program differs)
  assert float(jnp.max(jnp.abs(ref[0][0]["rssm"]["params"]["gru"]["gates"]["kernel"]))) > 1e-6
  assert float(jnp.max(jnp.abs(ref[1][0][0]["params"]["MLP_0"]["Dense_0"]["kernel"]))) > 1e-6


def test_prior_head_always_trains_only_the_prior_head_below_the_free_nats():
  """prior_head_always: below the free nats the prior's head (img_hidden, img_stats) gets the
  gradient of KL(sg(post) || prior) and every other parameter exactly the default's; the loss's
  value is the default's; above the free nats the gradients are the default's everywhere."""
  batch, key = make_batch(), jax.random.PRNGKey(3)
  head = ("img_hidden", "img_stats")
  for free in (0.0, 1e6):
    out = []
    for on in (False, True):
      agent = agents.make("infopower-nwj", OBS, A, free_nats=free, prior_head_always=on,
                          **agents.DEBUG_OVERRIDES)
      ts = agent.init(jax.random.PRNGKey(0))
      out.append(jax.jit(jax.value_and_grad(functools.partial(
          world_model.model_loss, agent.nets, agent.config), has_aux=True))(
              ts.params["model"], ts.params["actor"], batch, ts.lam, ts.c0, key))
    (loss0, _), g0 = out[0]
    (loss1, _), g1 = out[1]
    assert float(loss0) == float(loss1)
    for path, a in jax.tree_util.tree_leaves_with_path(g0):
      b = g1
      for k in path:
        b = b[k.key]
      in_head = any(getattr(k, "key", None) in head for k in path)
      if free and in_head:
        assert float(jnp.abs(a).max()) == 0.0 and float(jnp.abs(b).max()) > 0.0, path
      else:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=str(path))
  with pytest.raises(ValueError, match="prior_head_always"):
    agents.make("infopower-nwj", OBS, A, prior_head_always=True, free_nats_prior=True)
