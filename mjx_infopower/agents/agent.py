"""The agent object: `make(variant, obs_shape, action_size, **overrides)` -> Agent with pure
`init`, `update`, `init_carry`, `act`, `latents` (docs/INTERFACES.md).

One `update` is Algorithm 1's inner step: a primal step on the world model (Adam 6e-4) and a dual
step on lambda (world_model.py), then one actor and value step (Adam 8e-5) on an imagined rollout
from the batch's posteriors (behavior.py); all gradient norms clipped at 100. Nothing in the Agent
changes at run time: it holds the static config, modules and optimisers; everything that changes,
and the sweepable hyperparameters (empowerment weight, c0), is in the TrainState.
"""

from __future__ import annotations

from typing import Optional

import flax.struct
import jax
import jax.numpy as jnp
import optax

from mjx_infopower.agents import behavior, config as config_lib, dists, rssm, world_model


@flax.struct.dataclass
class TrainState:
  params: dict          # {"model": {...}, "actor": ..., "value": ...}
  opt_state: dict       # optax states, same keys
  lam: jax.Array        # dual variable lambda >= 0 (f32 [])
  emp_weight: jax.Array  # empowerment weight of the imagined reward (traced, f32 [])
  c0: jax.Array         # constraint level (traced, f32 [])
  step: jax.Array       # number of updates done (int32 [])


def squared_norm(tree):
  """The sum of squares of every leaf (f32), as optax.tree.norm(squared=True), as one reduction
  over the leaves concatenated: a sum of per-leaf reductions is a kernel per leaf and one per
  scalar add on a GPU (~125 launches per update for the clipping; docs/PERF_NOTES.md,
  thirty-ninth session); the concatenation costs one copy of the gradients."""
  leaves = [jnp.ravel(x).astype(jnp.float32) for x in jax.tree.leaves(tree)]
  return jnp.sum(jnp.square(jnp.concatenate(leaves))) if leaves else jnp.float32(0.0)


def clip_by_global_norm(max_norm: float) -> optax.GradientTransformation:
  """optax.clip_by_global_norm (0.2.9's form, its masked sqrt included) with the norm from
  `squared_norm`; the same empty state, so checkpoints are unchanged."""
  def update(updates, state, params=None):
    del params
    sq = squared_norm(updates)
    trigger = jnp.sqrt(sq) < max_norm
    norm = jnp.sqrt(jnp.where(trigger, 1.0, sq))   # the unused branch's VJP stays finite
    return jax.tree.map(lambda t: jax.lax.select(trigger, t, (t / norm.astype(t.dtype)) * max_norm),
                        updates), state
  return optax.GradientTransformation(lambda params: optax.EmptyState(), update)


def _optimizer(lr: float, cfg: config_lib.AgentConfig):
  return optax.chain(clip_by_global_norm(cfg.grad_clip), optax.adam(lr, eps=cfg.adam_eps))


class Agent:
  """Static description of one agent; every method is a pure function of its arguments."""

  def __init__(self, cfg: config_lib.AgentConfig, obs_shape, action_size: int):
    self.config = cfg
    self.obs_shape = tuple(int(s) for s in obs_shape)
    self.action_size = int(action_size)
    self.nets = world_model.build(cfg, self.obs_shape, self.action_size)
    self.opt = {"model": _optimizer(cfg.model_lr, cfg), "actor": _optimizer(cfg.actor_lr, cfg),
                "value": _optimizer(cfg.value_lr, cfg)}
    self.feature_size = cfg.stoch + cfg.deter

  def init(self, rng, emp_weight=None, c0=None) -> TrainState:
    """Fresh parameters, optimiser states and lambda; emp_weight / c0 default to the config's."""
    cfg = self.config
    params = world_model.init_params(self.nets, self.obs_shape, self.action_size, rng,
                                     self.config.inverse_features)
    opt_state = {k: self.opt[k].init(params[k]) for k in self.opt}
    f32 = lambda x, d: jnp.asarray(d if x is None else x, jnp.float32)
    return TrainState(params=params, opt_state=opt_state,
                      lam=jnp.asarray(cfg.lambda_init if cfg.dual else 1.0, jnp.float32),
                      emp_weight=f32(emp_weight, cfg.empowerment_weight), c0=f32(c0, cfg.c0),
                      step=jnp.zeros((), jnp.int32))

  def check_batch(self, batch):
    """Raise a ValueError naming the first field whose shape or dtype breaks the contract."""
    need = {"obs", "action", "reward", "first"}
    if not need <= set(batch):
      raise ValueError(f"batch is missing {sorted(need - set(batch))}")
    B, T = batch["first"].shape[:2]
    expect = {"obs": ((B, T) + self.obs_shape, jnp.uint8),
              "action": ((B, T, self.action_size), None), "reward": ((B, T), None),
              "first": ((B, T), jnp.bool_)}
    for k, (shape, dtype) in expect.items():
      if tuple(batch[k].shape) != shape:
        raise ValueError(f"batch[{k!r}] has shape {tuple(batch[k].shape)}, expected {shape}")
      if dtype is not None and batch[k].dtype != dtype:
        raise ValueError(f"batch[{k!r}] has dtype {batch[k].dtype}, expected {jnp.dtype(dtype)}")
    if T < 2:
      raise ValueError(f"sequences need T >= 2 steps, got T={T}")

  def update(self, ts: TrainState, batch, rng):
    """One model + dual + behaviour update; returns (TrainState, metrics of f32 scalars)."""
    self.check_batch(batch)
    cfg, nets = self.config, self.nets
    k_model, k_beh = jax.random.split(rng)
    params = ts.params

    grad_fn = jax.value_and_grad(world_model.model_loss, argnums=2, has_aux=True)
    with jax.named_scope("model_loss"):
      (_, (post, metrics, c_seq)), g_model = grad_fn(
          nets, cfg, params["model"], params["actor"], batch, ts.lam, ts.c0, k_model)
    lam = world_model.dual_update(cfg, ts.lam, c_seq, ts.c0)

    start = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), post)  # [B*T, .]
    beh_grad = jax.grad(behavior.behavior_loss, argnums=(2, 3), has_aux=True)
    with jax.named_scope("behavior"):
      (g_actor, g_value), beh_metrics = beh_grad(nets, cfg, params["actor"], params["value"],
                                                 params["model"], start, ts.emp_weight, k_beh)
    metrics.update(beh_metrics)

    grads = {"model": g_model, "actor": g_actor, "value": g_value}
    new_params, new_opt = {}, {}
    for k in ("model", "actor", "value"):
      with jax.named_scope("optimizer"):
        upd, new_opt[k] = self.opt[k].update(grads[k], ts.opt_state[k], params[k])
        new_params[k] = optax.apply_updates(params[k], upd)
        metrics["grad_norm/" + k] = jnp.sqrt(squared_norm(grads[k]))
    metrics.update({"dual/lambda": lam, "constraint/c0": ts.c0})
    metrics = {k: jnp.asarray(v, jnp.float32) for k, v in metrics.items()}
    new_ts = ts.replace(params=new_params, opt_state=new_opt, lam=lam, step=ts.step + 1)
    return new_ts, metrics

  def init_carry(self):
    """Recurrent state of one environment (no batch axis; vmap for many)."""
    return rssm.zero_state(self.config.deter, self.config.stoch)

  def act(self, params, carry, obs, prev_action, first, rng, explore: bool = True):
    """One posterior step on `obs` (uint8 [H, W, 3]) and one actor step.

    explore=True: a sample of the tanh-Gaussian actor plus Dreamer's Gaussian noise
    (cfg.expl_noise), clipped to [-1, 1], and a sampled posterior; explore=False: the actor's
    mode tanh(mean) and the posterior mean. Returns (carry, action f32 [A]).
    """
    cfg, nets = self.config, self.nets
    assert obs.shape == self.obs_shape, (obs.shape, self.obs_shape)
    k_post, k_act, k_noise = jax.random.split(rng, 3)
    carry, prev_action = rssm.reset_where(jnp.asarray(first), carry,
                                          jnp.asarray(prev_action, jnp.float32),
                                          self.init_carry())
    embed = nets.encoder.apply(params["model"]["encoder"], obs)
    eps_shape = (2, cfg.stoch)
    eps = jax.random.normal(k_post, eps_shape) if explore else jnp.zeros(eps_shape)
    post, _ = nets.rssm.apply(params["model"]["rssm"], carry, prev_action, embed, eps,
                              method=rssm.RSSM.obs_step)
    mean, std = nets.actor.apply(params["actor"], rssm.feature(post))
    if explore:
      action, _ = dists.tanh_gaussian_sample(k_act, mean, std)
      action = action + cfg.expl_noise * jax.random.normal(k_noise, action.shape)
      action = jnp.clip(action, -1.0, 1.0)
    else:
      action = dists.tanh_gaussian_mode(mean)
    return post, action

  def posterior(self, params, batch):
    """Posterior states {stoch, deter} [B, T, ...] of `batch` (means: deterministic)."""
    embed = self.nets.encoder.apply(params["model"]["encoder"], batch["obs"])
    post, _ = rssm.observe(self.nets.rssm, params["model"]["rssm"], embed, batch["action"],
                           batch["first"], jax.random.PRNGKey(0), sample=False,
                           unroll=self.config.scan_unroll)
    return post

  def latents(self, params, batch):
    """Posterior features [B, T, stoch + deter] (posterior means, deterministic) for `sim`."""
    return rssm.feature(self.posterior(params, batch))


def make(variant: str = "infopower-nwj", obs_shape=(64, 64, 3), action_size: int = 6,
         config: Optional[config_lib.AgentConfig] = None, **overrides) -> Agent:
  """Agent for `variant` (agents.VARIANTS) with AgentConfig field `overrides`, or an explicit
  `config` (then `variant` is ignored and overrides apply on top of it)."""
  cfg = config if config is not None else config_lib.load(variant)
  return Agent(cfg.replace(**overrides), obs_shape, action_size)
