"""Lower bounds on I(O; Z) (sec:contrastive) and the KL term with free nats (sec:practical).

Contrastive bounds take a score matrix S [N, N] with S[i, j] = f(z_i, o_j): row i is latent i
scored against every observation of the batch; the positive pair is the diagonal and every other
observation of the B x T batch (across time and across sequences) is a negative. Each returns the
estimate of I per sample (a mean over the N rows), in nats.

- NWJ (Nguyen, Wainwright, Jordan; paper eq. in sec:contrastive):
    I >= E_p(z,o)[f(z, o)] - e^{-1} E_p(z)p(o)[e^{f(z, o)}]
  The paper writes both expectations under q(z|o)p(o); the second must be under the product of
  marginals (Poole et al. 2019, "NWJ"), which is what the off-diagonal pairs sample.
- InfoNCE (van den Oord et al.; Poole et al. eq. 12):
    I >= E[ f(z_i, o_i) - log (1/N) sum_j e^{f(z_i, o_j)} ]  <= log N
  The paper's form drops the positive from the denominator (sum over t' != t); that is not a
  bound (it is unbounded above), so we keep the positive in, as the cited references do.
- BA (Barber-Agakov): I >= E[log q(o | z)] + H(O); H(O) is constant, so the reconstruction
  log-likelihood is the objective (Dreamer's decoder; unit-variance Gaussian on pixels).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_infopower.agents import dists


def _check_scores(scores):
  if scores.ndim != 2 or scores.shape[0] != scores.shape[1] or scores.shape[0] < 2:
    raise ValueError(f"scores must be a square [N, N] matrix with N >= 2, got {scores.shape}")
  return jnp.asarray(scores, jnp.float32)


NWJ_SCORE_CAP = 30.0   # scores above it grow logarithmically (see nwj)


def soft_cap(scores, cap: float):
  """s below `cap`; cap + log(1 + s - cap) above it, so exp(f) = e^cap (1 + s - cap) grows
  linearly in s there: its gradient stays e^cap, and no NaN comes from either branch."""
  return jnp.minimum(scores, cap) + jnp.log1p(jnp.maximum(scores - cap, 0.0))


def same_sequence_window(B: int, T: int, window: int):
  """[B*T, B*T] bool, True where two steps of the flattened B x T batch lie in the same sequence
  within `window` steps of each other (the diagonal included): the pairs negative_window leaves
  out of the negatives. window = 0 gives the identity."""
  if B == 1 and window >= T - 1:
    raise ValueError(f"negative_window={window} leaves no negatives in a batch of 1 x {T}")
  seq = jnp.repeat(jnp.arange(B), T)
  t = jnp.tile(jnp.arange(T), B)
  return (seq[:, None] == seq[None, :]) & (jnp.abs(t[:, None] - t[None, :]) <= window)


def _negatives(n, exclude):
  """Off-diagonal pairs that count as negatives: all of them, or those outside `exclude`."""
  neg = ~jnp.eye(n, dtype=bool)
  return neg if exclude is None else neg & ~exclude


def nwj(scores, cap: float = NWJ_SCORE_CAP, exclude=None):
  """NWJ estimate (nats per sample): mean_i f_ii - e^{-1} mean_{i != j} exp(f_ij), f = soft_cap(S).

  `exclude` ([N, N] bool, e.g. same_sequence_window) drops pairs from the negatives' mean; the
  marginal is then sampled from the remaining pairs only (a heuristic: neighbouring frames of one
  sequence are near-duplicates of the positive, not draws from p(o)).

  The off-diagonal mean is formed with a log-sum-exp. Raw exp(S) overflows float32 for one
  off-diagonal score above ~104 at N = 2500 (-inf estimate and gradient), and the squared
  gradient behind the global-norm clip from ~62 (an inf norm: the whole update zeroed). The
  soft cap leaves scores below `cap` untouched (the optimal critic, 1 + log p/q, sits at a few
  nats), keeps a bounded gradient that pulls a runaway score back, and the bound holds for any
  critic, this one included.
  """
  s = soft_cap(_check_scores(scores), cap)
  n = s.shape[0]
  neg = _negatives(n, exclude)
  count = n * (n - 1.0) if exclude is None else jnp.sum(neg)
  joint = jnp.mean(jnp.diagonal(s))
  log_marg = jax.nn.logsumexp(jnp.where(neg, s, -jnp.inf)) - jnp.log(count)
  return joint - jnp.exp(log_marg - 1.0)


def infonce(scores, exclude=None):
  """InfoNCE estimate (nats per sample): mean_i [S_ii - logsumexp_j S_ij] + log N, <= log N.

  With `exclude`, row i's sum runs over the positive and its own negatives, n_i of them in all,
  and log N becomes log n_i."""
  s = _check_scores(scores)
  n = s.shape[0]
  if exclude is None:
    return jnp.mean(jnp.diagonal(s) - jax.nn.logsumexp(s, axis=1)) + jnp.log(float(n))
  keep = _negatives(n, exclude) | jnp.eye(n, dtype=bool)
  lse = jax.nn.logsumexp(jnp.where(keep, s, -jnp.inf), axis=1)
  return jnp.mean(jnp.diagonal(s) - lse + jnp.log(jnp.sum(keep, axis=1).astype(jnp.float32)))


def ba_log_likelihood(target, mean):
  """log N(target; mean, I) summed over the trailing image axes [H, W, C] -> [...]."""
  target, mean = jnp.asarray(target, jnp.float32), jnp.asarray(mean, jnp.float32)
  assert target.shape == mean.shape, (target.shape, mean.shape)
  d = target.shape[-3] * target.shape[-2] * target.shape[-1]
  return -0.5 * jnp.sum((target - mean) ** 2, axis=(-3, -2, -1)) - 0.5 * d * dists.LOG_2PI


def kl_free_nats(kl, free_nats):
  """Dreamer's free nats: max(mean KL, free_nats), the mean taken over every element of `kl`
  (B x T). Below free_nats the term is constant, so it gives no gradient. Returns (clipped, mean).
  """
  mean_kl = jnp.mean(jnp.asarray(kl, jnp.float32))
  return jnp.maximum(mean_kl, free_nats), mean_kl


def kl_free_nats_prior_trained(post_mean, post_std, prior_mean, prior_std, free_nats):
  """KL(post || prior) with free nats that free the posterior only. Returns (term, mean KL).

  The term's value is Dreamer's max(mean KL, free_nats); its gradient splits the KL as
  KL(sg(post) || prior) + KL(post || sg(prior)) (the sum of the two has the full KL's gradient):
  the prior always gets the first part, the posterior the second only above free_nats. Above
  free_nats this equals `kl_free_nats` exactly; below it Dreamer's form gives no gradient at
  all, so a representation that carries under free_nats nats (contrastive objectives, early
  training) leaves the prior - which imagination rolls out - at its initialisation.
  """
  sg = jax.lax.stop_gradient
  kl_prior = jnp.mean(dists.gaussian_kl(sg(post_mean), sg(post_std), prior_mean, prior_std))
  kl_post = jnp.mean(dists.gaussian_kl(post_mean, post_std, sg(prior_mean), sg(prior_std)))
  term = jnp.maximum(kl_post, free_nats) + (kl_prior - sg(kl_prior))
  return term, sg(kl_post)
