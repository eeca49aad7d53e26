"""MI bounds, KL with free nats, lambda-returns and the dual step, on small hand-worked inputs,
and NWJ / InfoNCE on correlated Gaussians whose mutual information is known in closed form."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mjx_infopower.agents import behavior, bounds, config, dists, networks, world_model

E = math.e


def test_nwj_by_hand():
  # S = [[1, 0], [0, 1]]: joint mean = 1; off-diagonal exp mean = (e^0 + e^0) / 2 = 1;
  # NWJ = 1 - e^{-1} * 1 = 0.632121.
  assert float(bounds.nwj(jnp.array([[1.0, 0.0], [0.0, 1.0]]))) == pytest.approx(1 - 1 / E, 1e-5)
  # S = [[2, log 3], [log 5, 0]]: joint mean = (2 + 0) / 2 = 1; off-diagonal exp mean = (3 + 5)
  # / 2 = 4; NWJ = 1 - 4 / e = -0.471518.
  s = jnp.array([[2.0, math.log(3.0)], [math.log(5.0), 0.0]])
  assert float(bounds.nwj(s)) == pytest.approx(1 - 4 / E, 1e-5)


def test_infonce_by_hand():
  # S = [[1, 0], [0, 1]]: each row 1 - log(e^1 + e^0) = 1 - 1.313262; + log 2 -> 0.379885.
  s = jnp.array([[1.0, 0.0], [0.0, 1.0]])
  assert float(bounds.infonce(s)) == pytest.approx(1 - math.log(E + 1) + math.log(2), 1e-5)
  # All scores equal: every row is -log N, so the estimate is exactly 0.
  assert float(bounds.infonce(jnp.zeros((5, 5)))) == pytest.approx(0.0, abs=1e-6)
  # A huge diagonal saturates at log N (the positive dominates every denominator).
  assert float(bounds.infonce(100.0 * jnp.eye(4))) == pytest.approx(math.log(4), 1e-5)


def test_bounds_reject_bad_scores():
  with pytest.raises(ValueError, match="square"):
    bounds.nwj(jnp.zeros((3, 4)))
  with pytest.raises(ValueError, match="N >= 2"):
    bounds.infonce(jnp.zeros((1, 1)))


def test_ba_and_gaussians_by_hand():
  # Target equals mean on a 1x1x3 image: log-lik = -0.5 * 3 * log(2 pi) = -2.756816.
  x = jnp.zeros((1, 1, 3))
  log_2pi = math.log(2 * math.pi)
  assert float(bounds.ba_log_likelihood(x, x)) == pytest.approx(-1.5 * log_2pi, 1e-5)
  # Off by 1 in each of 3 pixels: additionally -0.5 * 3 = -1.5.
  assert float(bounds.ba_log_likelihood(x + 1, x)) == pytest.approx(
      -1.5 - 1.5 * log_2pi, 1e-5)
  # KL(N(1, 1) || N(0, 1)) = 0.5; KL(N(0, 2) || N(0, 1)) = 0.5 (4 - 1 - log 4) = 0.806853.
  assert float(dists.gaussian_kl(jnp.ones(1), jnp.ones(1), jnp.zeros(1), jnp.ones(1))) == \
      pytest.approx(0.5, 1e-6)
  assert float(dists.gaussian_kl(jnp.zeros(1), 2 * jnp.ones(1), jnp.zeros(1), jnp.ones(1))) == \
      pytest.approx(0.5 * (3 - math.log(4)), 1e-6)
  # Entropy of N(0, 1) in 2-d: 2 * 0.5 log(2 pi e) = 2.837877.
  entropy = float(dists.gaussian_entropy(jnp.ones(2)))
  assert entropy == pytest.approx(math.log(2 * math.pi * E), 1e-6)


def test_tanh_gaussian_log_prob_matches_change_of_variables():
  mean, std = jnp.array([0.3, -1.0]), jnp.array([0.5, 2.0])
  a, logp = dists.tanh_gaussian_sample(jax.random.PRNGKey(0), mean, std)
  u = jnp.arctanh(a)
  expect = dists.gaussian_log_prob(u, mean, std) - jnp.sum(jnp.log(1 - a ** 2))
  assert float(logp) == pytest.approx(float(expect), abs=1e-3)


def test_kl_free_nats():
  kl = jnp.array([[1.0, 2.0], [3.0, 6.0]])   # mean 3
  clipped, mean = bounds.kl_free_nats(kl, 2.0)
  assert float(clipped) == 3.0 and float(mean) == 3.0
  clipped, _ = bounds.kl_free_nats(kl, 4.0)
  assert float(clipped) == 4.0
  # Below the free nats the term is constant: no gradient reaches the KL.
  g = jax.grad(lambda k: bounds.kl_free_nats(k, 4.0)[0])(kl)
  assert float(jnp.abs(g).sum()) == 0.0
  g = jax.grad(lambda k: bounds.kl_free_nats(k, 2.0)[0])(kl)
  np.testing.assert_allclose(g, jnp.full((2, 2), 0.25))


def test_kl_free_nats_prior_trained():
  """Same value as Dreamer's free nats; below them the prior still gets the KL's gradient and the
  posterior none; above them the gradients equal the plain KL's."""
  from mjx_infopower.agents import dists
  k = jax.random.split(jax.random.PRNGKey(0), 4)
  pm, ps = jax.random.normal(k[0], (4, 5, 3)), jnp.exp(0.3 * jax.random.normal(k[1], (4, 5, 3)))
  qm, qs = pm + 0.3 * jax.random.normal(k[2], (4, 5, 3)), ps * 1.1   # post ~ prior: KL small
  kl = dists.gaussian_kl(qm, qs, pm, ps)
  for free in (0.0, 100.0):
    term, mean = bounds.kl_free_nats_prior_trained(qm, qs, pm, ps, free)
    assert float(term) == pytest.approx(max(float(jnp.mean(kl)), free), rel=1e-6)
    assert float(mean) == pytest.approx(float(jnp.mean(kl)), rel=1e-6)
  f = lambda free: jax.grad(lambda a: bounds.kl_free_nats_prior_trained(*a, free)[0])((qm, qs, pm, ps))
  g_below, g_above = f(100.0), f(0.0)
  assert float(jnp.abs(g_below[0]).sum()) == 0.0 and float(jnp.abs(g_below[1]).sum()) == 0.0
  assert float(jnp.abs(g_below[2]).sum()) > 0.0            # the prior keeps learning
  g_plain = jax.grad(lambda a: jnp.mean(dists.gaussian_kl(*a)))((qm, qs, pm, ps))
  for a, b in zip(g_above, g_plain):
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
  for a, b in zip(g_below[2:], g_plain[2:]):                # prior side: the full KL gradient
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)


def test_lambda_return_by_hand():
  # K = 2, reward [1, 2], value [10, 20] (V_1 = 20), bootstrap 30, discount 0.5, lambda 0.5.
  # R_1 = 2 + 0.5 * (0.5 * 30 + 0.5 * 30) = 17
  # R_0 = 1 + 0.5 * (0.5 * V_1 + 0.5 * R_1) = 1 + 0.5 * (10 + 8.5) = 10.25
  r, v, b = jnp.array([[1.0], [2.0]]), jnp.array([[10.0], [20.0]]), jnp.array([30.0])
  for fn in (behavior.lambda_return, behavior.lambda_return_scan):
    np.testing.assert_allclose(fn(r, v, b, 0.5, 0.5)[:, 0], [10.25, 17.0])
    # lambda = 1: Monte Carlo with bootstrap, R_0 = 1 + 0.5 * (2 + 0.5 * 30) = 9.5.
    np.testing.assert_allclose(fn(r, v, b, 0.5, 1.0)[:, 0], [9.5, 17.0])
    # lambda = 0: one-step TD, R_0 = 1 + 0.5 * 20 = 11.
    np.testing.assert_allclose(fn(r, v, b, 0.5, 0.0)[:, 0], [11.0, 17.0])


@pytest.mark.parametrize("shape, lambda_", [((14, 37), 0.95), ((5, 3, 2), 0.0), ((1, 4), 1.0)])
def test_lambda_return_closed_form_equals_the_recurrence(shape, lambda_):
  """The closed form (one [K, K] matmul) against the reversed scan on fresh random inputs:
  values and the gradients with respect to reward, value and bootstrap."""
  k_r, k_v, k_b, k_w = jax.random.split(jax.random.PRNGKey(shape[0] + int(10 * lambda_)), 4)
  r, v = jax.random.normal(k_r, shape), 10.0 * jax.random.normal(k_v, shape)
  b, w = 10.0 * jax.random.normal(k_b, shape[1:]), jax.random.normal(k_w, shape)
  loss = lambda fn: lambda r, v, b: jnp.sum(w * fn(r, v, b, 0.99, lambda_))
  np.testing.assert_allclose(behavior.lambda_return(r, v, b, 0.99, lambda_),
                             behavior.lambda_return_scan(r, v, b, 0.99, lambda_), rtol=1e-5, atol=1e-4)
  g_fast = jax.grad(loss(behavior.lambda_return), argnums=(0, 1, 2))(r, v, b)
  g_ref = jax.grad(loss(behavior.lambda_return_scan), argnums=(0, 1, 2))(r, v, b)
  for a, c in zip(g_fast, g_ref):
    np.testing.assert_allclose(a, c, rtol=1e-5, atol=1e-5)


def test_dual_update_direction():
  cfg = config.AgentConfig(dual_lr=0.01, lambda_max=5.0)
  def step(lam, c):
    return float(world_model.dual_update(cfg, jnp.float32(lam), jnp.float32(c), 1000.0))
  assert step(1.0, 900.0) == pytest.approx(2.0)      # violated (C < c0): lambda rises by 0.01*100
  assert step(1.0, 1050.0) == pytest.approx(0.5)     # met: lambda falls by 0.01*50
  assert step(1.0, 3000.0) == 0.0                    # projected onto lambda >= 0
  assert step(4.5, 0.0) == 5.0                       # and onto lambda <= lambda_max
  fixed = config.AgentConfig(dual=False)
  assert float(world_model.dual_update(fixed, jnp.float32(1.0), jnp.float32(0.0), 1000.0)) == 1.0


# --- correlated Gaussians: x, y in R^d, each pair (x_i, y_i) standard normal with correlation rho,
# --- so I(X; Y) = -d/2 log(1 - rho^2).

def _sample(rng, n, d, rho):
  kx, ke = jax.random.split(rng)
  x = jax.random.normal(kx, (n, d))
  y = rho * x + math.sqrt(1 - rho ** 2) * jax.random.normal(ke, (n, d))
  return x, y


def _scores(p, x, y):
  """Quadratic critic f(x_i, y_j) = sum_k a_k x_ik y_jk + b_k x_ik^2 + c_k y_jk^2 + e: it contains
  the optimal critic log p(y|x)/p(y) (+ const), so training can reach the true MI."""
  return ((x * p["a"]) @ y.T + (x ** 2 @ p["b"])[:, None] + (y ** 2 @ p["c"])[None, :] + p["e"])


def _train_critic(bound, d, rho, n, steps=300, seed=0):
  p = {"a": jnp.zeros(d), "b": jnp.zeros(d), "c": jnp.zeros(d), "e": jnp.zeros(())}
  opt = optax.adam(0.05)

  def step(carry, key):
    p, s = carry
    x, y = _sample(key, n, d, rho)
    g = jax.grad(lambda p: -bound(_scores(p, x, y)))(p)
    upd, s = opt.update(g, s, p)
    return (optax.apply_updates(p, upd), s), None

  (p, _), _ = jax.jit(lambda p, s, ks: jax.lax.scan(step, (p, s), ks))(
      p, opt.init(p), jax.random.split(jax.random.PRNGKey(seed), steps))
  return p


def _estimate(bound, p, d, rho, n, reps=4):
  ests = [float(bound(_scores(p, *_sample(jax.random.PRNGKey(100 + r), n, d, rho))))
          for r in range(reps)]
  return float(np.mean(ests))


@pytest.mark.parametrize("name", ["nwj", "nce"])
def test_bounds_on_correlated_gaussians(name):
  bound = {"nwj": bounds.nwj, "nce": bounds.infonce}[name]
  d, rho = 2, 0.8
  true_mi = -d / 2 * math.log(1 - rho ** 2)    # 1.021651 nats
  zero = {"a": jnp.zeros(d), "b": jnp.zeros(d), "c": jnp.zeros(d), "e": jnp.zeros(())}
  untrained = _estimate(bound, zero, d, rho, 512)
  assert untrained < true_mi - 0.3, untrained    # NWJ: -1/e; InfoNCE: 0
  trained = _estimate(bound, _train_critic(bound, d, rho, n=128), d, rho, 1024)
  # Below the truth (a lower bound; 0.05 allows the Monte Carlo error of 4 x 1024 samples) and
  # close to it once the critic is trained.
  assert true_mi - 0.15 < trained < true_mi + 0.05, (trained, true_mi)


def _optimal_critic(d, rho, shift):
  """f*(x, y) = shift + log p(y|x)/p(y) = shift + sum_k [-0.5 log(1 - rho^2) - (y - rho x)^2 /
  (2 (1 - rho^2)) + y^2 / 2]: a = rho / (1 - rho^2), b = -rho^2 / (2 (1 - rho^2)),
  c = 1/2 - 1 / (2 (1 - rho^2)), e = shift - d/2 log(1 - rho^2)."""
  s2 = 1 - rho ** 2
  return {"a": jnp.full(d, rho / s2), "b": jnp.full(d, -rho ** 2 / (2 * s2)),
          "c": jnp.full(d, 0.5 - 0.5 / s2), "e": jnp.asarray(shift - d / 2 * math.log(s2))}


def test_nwj_with_optimal_critic_is_tight():
  # NWJ's optimal critic is 1 + log p(y|x)/p(y); with it the estimate equals I in expectation.
  d, rho = 2, 0.8
  true_mi = -d / 2 * math.log(1 - rho ** 2)
  assert _estimate(bounds.nwj, _optimal_critic(d, rho, 1.0), d, rho, 1024) == pytest.approx(
      true_mi, abs=0.05)


def test_infonce_saturates_at_log_n():
  # I = -log(1 - 0.999^2) = 6.21 nats > log 8 = 2.08: with 8 samples InfoNCE cannot exceed log 8,
  # even with the optimal critic log p(y|x)/p(y), which gets it close to log 8.
  d, rho, n = 2, 0.999, 8
  est = _estimate(bounds.infonce, _optimal_critic(d, rho, 0.0), d, rho, n, reps=16)
  assert math.log(n) - 0.3 < est <= math.log(n) + 1e-6, est


def test_nwj_stays_finite_for_huge_scores():
  """One runaway negative score must not make the estimate, its gradient or the gradient's global
  norm (what the clip at 100 divides by) inf / NaN, and the gradient must still push it down."""
  for big in (62.0, 80.0, 150.0, 1e4):
    s = jnp.zeros((2500, 2500)).at[0, 1].set(big)
    value, grad = jax.value_and_grad(bounds.nwj)(s)
    norm = optax.global_norm(grad)
    assert np.isfinite(float(value)) and np.isfinite(float(norm)), (big, value, norm)
    assert float(grad[0, 1]) < 0                        # ascent on the bound lowers that score
  small = jax.random.normal(jax.random.PRNGKey(0), (6, 6)) * 5
  assert float(bounds.nwj(small)) == float(bounds.nwj(small, cap=jnp.inf))   # untouched below it
  x = jnp.array([-5.0, 29.0, 30.0, 31.0, 1e6])
  np.testing.assert_allclose(bounds.soft_cap(x, 30.0), [-5.0, 29.0, 30.0, 30 + np.log(2), 30 + np.log1p(1e6 - 30)],
                             rtol=1e-6)


def test_critic_baseline_shifts_rows_only():
  """b(z_i) moves row i by one constant: InfoNCE is unchanged, NWJ is not (and can use it)."""
  feat, embed = jax.random.normal(jax.random.PRNGKey(0), (2, 6, 5))
  plain, based = networks.BilinearCritic(4), networks.BilinearCritic(4, baseline_layers=2)
  params = based.init(jax.random.PRNGKey(1), feat, embed)
  s_plain = plain.apply({"params": {k: v for k, v in params["params"].items() if k != "baseline"}},
                        feat, embed)
  s_based = based.apply(params, feat, embed)
  shift = np.asarray(s_based - s_plain)
  np.testing.assert_allclose(shift, np.broadcast_to(shift[:, :1], shift.shape), atol=1e-5)
  assert np.ptp(shift[:, 0]) > 1e-3                      # a different constant per row
  assert float(bounds.infonce(s_based)) == pytest.approx(float(bounds.infonce(s_plain)), abs=1e-5)
  assert abs(float(bounds.nwj(s_based)) - float(bounds.nwj(s_plain))) > 1e-4


def test_nwj_shift_removes_the_level_gradient_at_initialisation():
  """AgentConfig.nwj_shift = 1: NWJ of S + 1 = 1 + mean_i S_ii - mean_{i != j} e^{S_ij} (nwj's
  formula with e^{-1} e^{S + 1} = e^S). At S = 0 (an untrained critic) it is 0, the unshifted
  one -1/e; along a common level c (S + c) the shifted gradient is 1 - e^0 = 0 there, the
  unshifted one 1 - e^{-1} = 0.632: most of the raw critic's first gradient goes to its level."""
  n = 5
  s = jax.random.normal(jax.random.PRNGKey(0), (n, n))
  e = np.exp(np.asarray(s, np.float64))
  by_hand = 1 + np.trace(np.asarray(s)) / n - (e.sum() - np.trace(e)) / (n * (n - 1))
  assert float(bounds.nwj(s + 1.0)) == pytest.approx(by_hand, rel=1e-5)
  zero = jnp.zeros((4, 4))
  assert float(bounds.nwj(zero + 1.0)) == pytest.approx(0.0, abs=1e-6)
  assert float(bounds.nwj(zero)) == pytest.approx(-1 / E, abs=1e-6)
  level_grad = lambda shift: float(jax.grad(lambda c: bounds.nwj(zero + c + shift))(0.0))
  assert level_grad(1.0) == pytest.approx(0.0, abs=1e-6)
  assert level_grad(0.0) == pytest.approx(1 - 1 / E, abs=1e-6)


def test_negative_window_drops_same_sequence_neighbours():
  """B = 2 sequences of T = 2 (rows 0, 1 | 2, 3), window 1: each row's only negatives are the
  other sequence's two frames. S = 2 I, so the negatives all score 0:
    NWJ = mean diag - e^{-1} mean_neg e^0 = 2 - 1/e (the same-sequence 5s are not counted);
    InfoNCE = mean_i [2 - log(e^2 + 2)] + log 3 (positive + 2 negatives per row)."""
  s = 2.0 * jnp.eye(4)
  s = s.at[0, 1].set(5.0).at[1, 0].set(5.0).at[2, 3].set(5.0).at[3, 2].set(5.0)
  ex = bounds.same_sequence_window(2, 2, 1)
  np.testing.assert_array_equal(ex, np.kron(np.eye(2), np.ones((2, 2))).astype(bool))
  assert float(bounds.nwj(s, exclude=ex)) == pytest.approx(2 - 1 / E, 1e-5)
  assert float(bounds.infonce(s, exclude=ex)) == pytest.approx(2 - math.log(E**2 + 2) + math.log(3), 1e-5)
  # window 0 excludes only the diagonal: the plain bounds
  rnd = jax.random.normal(jax.random.PRNGKey(0), (6, 6))
  ex0 = bounds.same_sequence_window(2, 3, 0)
  assert float(bounds.nwj(rnd, exclude=ex0)) == pytest.approx(float(bounds.nwj(rnd)), abs=1e-6)
  assert float(bounds.infonce(rnd, exclude=ex0)) == pytest.approx(float(bounds.infonce(rnd)), abs=1e-6)
  with pytest.raises(ValueError, match="no negatives"):
    bounds.same_sequence_window(1, 4, 3)
