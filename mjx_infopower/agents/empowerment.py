"""Variational empowerment I(A_{t-1}; Z_t | Z_{t-1}) (sec:controllable, appendix sec:derivations):

    I(a_{t-1}; z_t | z_{t-1}) >= E[log q_psi(a_{t-1} | z_t, z_{t-1})] + E[H(pi(a_{t-1} | z_{t-1}))]

q_psi is the inverse-dynamics model (a diagonal Gaussian over the action, tanh mean, unit std by
default: `inverse_std`; learned with floor `inverse_min_std` when inverse_std = 0); the entropy
of the tanh-Gaussian policy has no closed form, so it is
estimated with one reparameterised sample, H ~ -log pi(a), a ~ pi. The same bound is used inside
the representation constraint C_t (world_model.py) and as the intrinsic reward of imagined
rollouts (behavior.py).
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from mjx_infopower.agents import config as config_lib, dists, rssm


def inverse_input(features: str, states):
  """The inverse model's view of RSSM states (dict of [..., .]): AgentConfig.inverse_features
  "full" is the heads' feature [stoch, deter], "stoch" the stochastic state alone."""
  if features not in config_lib.INVERSE_FEATURES:
    raise ValueError(f"inverse_features must be one of {config_lib.INVERSE_FEATURES}, "
                     f"got {features!r}")
  return rssm.feature(states) if features == "full" else states["stoch"]


def inverse_log_prob(inverse, params, feat, prev_feat, action):
  """log q_psi(action | z_t = feat, z_{t-1} = prev_feat), [...] from [..., D] and [..., A]."""
  assert feat.shape == prev_feat.shape, (feat.shape, prev_feat.shape)
  assert feat.shape[:-1] == action.shape[:-1], (feat.shape, action.shape)
  mean, std = inverse.apply(params, jnp.concatenate([feat, prev_feat], -1))
  return dists.gaussian_log_prob(action, mean, std)


def log_normalizer(action_size: int, std: float) -> float:
  """log q_psi's largest value for a fixed-std diagonal Gaussian (at action = mean):
  -A (log std + log(2 pi) / 2). Subtracting it centres the bonus at <= 0."""
  if std <= 0:
    raise ValueError(f"log_normalizer needs a fixed std > 0, got {std}")
  return -action_size * (math.log(std) + 0.5 * dists.LOG_2PI)


def bound(log_q, log_pi):
  """One-sample estimate of the empowerment lower bound: log q(a | z', z) - log pi(a | z)."""
  return log_q - log_pi
