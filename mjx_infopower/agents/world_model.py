"""World model: the networks, the representation objective (the Lagrangian of sec:practical) and
the dual update of lambda (Algorithm 1, appendix sec:appendixprimaldual).

    L = sum_t I_obs(o_t; z_t) + lambda (sum_t C_t - c0),
    C_t = -KL(post_t || prior_t) + log q(r_t | z_t) [+ log q(a_{t-1} | z_t, z_{t-1}) + H(pi)]

Scale (what c0 = 1000 means): both sums run over the T steps of one training sequence (the
paper's sum over t = 0..H-1, H the sequence length, 50 at the paper's settings) and are averaged
over the B sequences of the batch. So the constraint reads "per sequence of T steps, the forward,
reward and empowerment bounds add up to at least c0 nats". Every C_t term is a per-step quantity:
the KL is Dreamer's free-nats form (max(mean KL, free_nats), applied per step, so T * that in the
sum; `free_nats_prior=True` trains the prior below the free nats instead, see
bounds.kl_free_nats_prior_trained; `prior_head_always=True` trains the prior's head alone below
them); the empowerment term is summed over the T - 1 transitions
inside a sequence that do not cross an episode start. The model is trained by gradient descent
on -L / T: dividing by the constant T keeps Adam and the clip-at-100 on Dreamer's per-step scale
and changes no optimum.
lambda then takes a projected dual step lambda <- clip(lambda - dual_lr (C - c0), 0, lambda_max)
with C measured on the batch (it rises while the constraint is violated, falls to 0 once met).
At the defaults (lambda_init = lambda_max = 1, and every C_t < 0 < c0: README "Decisions") the
step never moves lambda off its cap.
With `dual=False` (Dreamer, C-Dreamer) lambda stays 1 and -L / T is the plain per-step objective
(Dreamer's ELBO for obs_bound="ba").
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import jax
import jax.numpy as jnp

from mjx_infopower.agents import bounds, config as config_lib, dists, empowerment, networks, rssm


@dataclasses.dataclass(frozen=True)
class Nets:
  """The flax modules of one agent (static; parameters live in the TrainState)."""
  encoder: networks.Encoder
  rssm: rssm.RSSM
  reward: networks.MLP
  inverse: Optional[networks.GaussianHead]
  critic: Optional[networks.BilinearCritic]
  decoder: Optional[networks.Decoder]
  actor: networks.Actor
  value: networks.MLP


def build(cfg: config_lib.AgentConfig, obs_shape, action_size: int) -> Nets:
  """Modules for `cfg`; checks the image is large enough for the conv stack."""
  if len(obs_shape) != 3 or obs_shape[-1] != 3:
    raise ValueError(f"obs_shape must be (H, W, 3), got {tuple(obs_shape)}")
  if action_size < 1:
    raise ValueError(f"action_size must be >= 1, got {action_size}")
  networks.encoder_output_size(obs_shape[:2], cfg.encoder_channels, cfg.encoder_kernel)
  dt = jnp.bfloat16 if cfg.compute_dtype == "bfloat16" else jnp.float32
  mlp = dict(units=cfg.units, layers=cfg.layers, dtype=dt,
             align=config_lib.resolve_dense_align(cfg.dense_align), dw_chunks=cfg.dw_chunks)
  return Nets(
      encoder=networks.Encoder(tuple(cfg.encoder_channels), cfg.encoder_kernel, dtype=dt,
                               conv_impl=config_lib.resolve_conv_impl(cfg.conv_impl),
                               in_align=config_lib.resolve_conv_in_align(cfg.conv_in_align,
                                                                         cfg.compute_dtype)),
      rssm=rssm.RSSM(cfg.deter, cfg.stoch, cfg.rssm_hidden, cfg.min_std, dtype=dt),
      reward=networks.MLP(1, **mlp),
      inverse=(networks.GaussianHead(action_size, min_std=cfg.inverse_min_std, tanh_mean=True,
                                     fixed_std=cfg.inverse_std,
                                     **mlp) if cfg.empowerment_repr else None),
      critic=(networks.BilinearCritic(cfg.critic_dim, dtype=dt,
                                      baseline_layers=cfg.critic_baseline_layers)
              if cfg.obs_bound in config_lib.CONTRASTIVE_BOUNDS else None),
      decoder=(networks.Decoder(tuple(obs_shape[:2]), tuple(cfg.encoder_channels),
                                cfg.encoder_kernel, dtype=dt,
                                conv_impl=config_lib.resolve_conv_impl(cfg.conv_impl, "decoder"))
               if cfg.obs_bound == "ba" else None),
      actor=networks.Actor(action_size, init_std=cfg.actor_init_std, min_std=cfg.actor_min_std,
                           **mlp),
      value=networks.MLP(1, **mlp),
  )


def init_params(nets: Nets, obs_shape, action_size: int, rng, inverse_features: str) -> dict:
  """{"model": {encoder, rssm, reward, [inverse], [critic], [decoder]}, "actor", "value"};
  `inverse_features` is the config's (the inverse model's input width depends on it)."""
  keys = iter(jax.random.split(rng, 8))
  obs = jnp.zeros((2,) + tuple(obs_shape), jnp.uint8)
  embed = jax.eval_shape(nets.encoder.init_with_output, next(keys), obs)[0]
  embed = jnp.zeros(embed.shape, jnp.float32)
  state = rssm.zero_state(nets.rssm.deter, nets.rssm.stoch, (2,))
  feat = rssm.feature(state)
  action = jnp.zeros((2, action_size), jnp.float32)
  model = {
      "encoder": nets.encoder.init(next(keys), obs),
      "rssm": nets.rssm.init(next(keys), state, action, embed, jnp.zeros((2, 2, nets.rssm.stoch))),
      "reward": nets.reward.init(next(keys), feat),
  }
  k = next(keys)
  if nets.inverse is not None:
    x = empowerment.inverse_input(inverse_features, state)
    model["inverse"] = nets.inverse.init(k, jnp.concatenate([x, x], -1))
  if nets.critic is not None:
    model["critic"] = nets.critic.init(k, feat, embed)
  if nets.decoder is not None:
    model["decoder"] = nets.decoder.init(k, feat)
  return {"model": model, "actor": nets.actor.init(next(keys), feat),
          "value": nets.value.init(next(keys), feat)}


def model_loss(nets: Nets, cfg: config_lib.AgentConfig, model_params, actor_params, batch,
               lam, c0, rng):
  """-L / T for one batch; returns (loss, (posterior states [B, T, .], metrics, C)).

  `lam` and `c0` are traced scalars; gradients flow to `model_params` only (the actor enters the
  entropy term of C with stop_gradient on its parameters and on its input features).
  """
  obs, action, reward, first = batch["obs"], batch["action"], batch["reward"], batch["first"]
  B, T = first.shape
  assert obs.shape[:2] == (B, T) and action.shape[:2] == (B, T) and reward.shape == (B, T), (
      obs.shape, action.shape, reward.shape, (B, T))
  k_obs, k_ent = jax.random.split(rng)
  with jax.named_scope("encoder"):
    embed = nets.encoder.apply(model_params["encoder"], obs)                     # [B, T, E]
  with jax.named_scope("observe"):
    post, prior = rssm.observe(nets.rssm, model_params["rssm"], embed, action, first, k_obs,
                               unroll=cfg.scan_unroll, hoist_grads=cfg.hoist_scan_grads,
                               dw_chunks=cfg.dw_chunks)
  feat = rssm.feature(post)                                                      # [B, T, D]
  metrics = {}

  # Forward term: -KL(post || prior) with free nats.
  if cfg.free_nats_prior:
    kl_clipped, kl_mean = bounds.kl_free_nats_prior_trained(
        post["mean"], post["std"], prior["mean"], prior["std"], cfg.free_nats)
  else:   # Dreamer's: below free_nats neither side gets a gradient
    kl = dists.gaussian_kl(post["mean"], post["std"], prior["mean"], prior["std"])  # [B, T]
    kl_clipped, kl_mean = bounds.kl_free_nats(kl, cfg.free_nats)
  kl_above = kl_mean > cfg.free_nats   # the KL term gives the posterior a gradient (either form)
  if cfg.prior_head_always:   # Dreamer's form only (AgentConfig.check): below the free nats, the
    with jax.named_scope("prior_head"):   # prior's head alone learns the KL
      sg = jax.lax.stop_gradient
      head_mean, head_std = nets.rssm.apply(model_params["rssm"], sg(post["deter"]),
                                            method=rssm.RSSM.prior_stats)
      kl_head = jnp.mean(dists.gaussian_kl(sg(post["mean"]), sg(post["std"]), head_mean, head_std))
      # value unchanged; above the free nats the KL's own gradient already trains the head
      kl_clipped = kl_clipped + jnp.where(kl_above, 0.0, kl_head - sg(kl_head))
  # Reward term: log q(r | z), unit-variance Gaussian.
  with jax.named_scope("reward_head"):
    reward_ll = dists.gaussian_log_prob(reward[..., None],
                                        nets.reward.apply(model_params["reward"], feat), 1.0)
  c_seq = T * (jnp.mean(reward_ll) - kl_clipped)
  # 1 where the KL is above the free nats, i.e. where it gives the posterior (and, in Dreamer's
  # form, the prior that imagination rolls out) a gradient: averaged over an iteration, the share
  # of its updates that train them (docs/PERF_NOTES.md, forty-second session)
  metrics.update({"loss/kl": kl_mean, "loss/reward": jnp.mean(reward_ll),
                  "loss/kl_above_free_nats": kl_above.astype(jnp.float32)})

  if nets.inverse is not None:   # empowerment: log q(a_{t-1} | z_t, z_{t-1}) + H(pi(. | z_{t-1}))
    with jax.named_scope("inverse"):
      valid = jnp.logical_not(first[:, 1:]).astype(jnp.float32)                    # [B, T-1]
      x = empowerment.inverse_input(cfg.inverse_features, post)
      log_q = empowerment.inverse_log_prob(nets.inverse, model_params["inverse"], x[:, 1:],
                                           x[:, :-1], action[:, 1:])
      # H(pi(. | z_{t-1})) is a constant of the model: the data's actions came from the policy,
      # whatever z is, so no gradient may reach the features through the actor (it would move
      # the representation to where the actor happens to be random).
      mean, std = nets.actor.apply(jax.lax.stop_gradient(actor_params),
                                   jax.lax.stop_gradient(feat[:, :-1]))
      _, log_pi = dists.tanh_gaussian_sample(k_ent, mean, std)
      emp = empowerment.bound(log_q, log_pi)                                       # [B, T-1]
      c_seq = c_seq + jnp.mean(jnp.sum(valid * emp, axis=1))
      n_valid = jnp.maximum(jnp.sum(valid), 1.0)
      metrics.update({"loss/inverse": jnp.sum(valid * log_q) / n_valid,
                      "loss/entropy": -jnp.sum(valid * log_pi) / n_valid})

  # Observation term I(o_t; z_t), estimated per step.
  if cfg.obs_bound in config_lib.CONTRASTIVE_BOUNDS:
    with jax.named_scope("obs_bound"):
      scores = nets.critic.apply(model_params["critic"], feat.reshape(B * T, -1),
                                 embed.reshape(B * T, -1))
      exclude = (bounds.same_sequence_window(B, T, cfg.negative_window)
                 if cfg.negative_window else None)
      i_step = (bounds.nwj(scores + cfg.nwj_shift, exclude=exclude) if cfg.obs_bound == "nwj"
                else bounds.infonce(scores, exclude=exclude))
  elif cfg.obs_bound == "ba":
    with jax.named_scope("decoder"):
      recon = nets.decoder.apply(model_params["decoder"], feat)
      i_step = jnp.mean(bounds.ba_log_likelihood(networks.preprocess(obs), recon))
  else:
    i_step = jnp.zeros((), jnp.float32)
  if cfg.obs_bound != "none":
    metrics["loss/" + {"nwj": "nwj", "nce": "nce", "ba": "recon"}[cfg.obs_bound]] = i_step

  lagrangian = T * i_step + lam * (c_seq - c0)
  loss = -lagrangian / T
  metrics.update({"mi/obs": i_step, "constraint/C": c_seq, "loss/model": loss})
  return loss, (post, metrics, c_seq)


def dual_update(cfg: config_lib.AgentConfig, lam, c_seq, c0):
  """Projected dual descent on lambda: dL/dlambda = C - c0 (no-op when cfg.dual is False)."""
  if not cfg.dual:
    return lam
  step = lam - cfg.dual_lr * (jax.lax.stop_gradient(c_seq) - c0)
  return jnp.clip(step, 0.0, cfg.lambda_max)

