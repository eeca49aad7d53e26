"""How long does the value net take to learn a constant offset in the imagined reward?

The question behind it (docs/PERF_NOTES.md, thirty-fourth session): with the unit-std inverse model
at its ceiling, InfoPower's policy bonus log q(a_{t-1} | z_t, z_{t-1}) adds about -0.92 nats per
action dimension to every imagined reward (walker: 6 x -0.92 = -5.51), so the value net has to
reach V ~ -5.51 / (1 - discount) = -551 before its slope in z means anything. The walker GPU runs
of infopower-nwj and -nce had value losses of 230-570 until ~40k env steps and learned only after
that; dreamer's (no bonus) was under 10 from the start.

This script isolates that one mechanism. It trains the agent's own value net and optimiser
(`agents.make()`'s `nets.value` and `opt["value"]`: clip at grad_clip, Adam at value_lr) on
synthetic features shaped like the RSSM's (stochastic ~ N(0, 1), deterministic tanh of a normal),
with Dreamer's bootstrapped targets

    target(z) = s(z) + c * sum_{k<H} discount^k + discount^H * V_old(z')

where s(z) is a "task" signal (a random linear function of z, std `--signal-std`), c the constant
per-step bonus, z' fresh features and V_old the current net under stop_gradient (so, like the
lambda-return, the offset must propagate through the bootstrap). The fixed point is
V*(z) = s(z) + const. It reports, every `--every` updates, the value loss against the current
target and the R^2 of V against s(z): the part of V whose slope drives the actor. One row per
offset c: 0 (dreamer, or `empowerment_center=True`), cartpole's -0.92 and walker's -5.51.

  python scripts/value_offset_check.py --updates 5000 --out docs/results/cpu_value_offset_s34.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import optax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from mjx_infopower import outputs  # noqa: E402
from mjx_infopower import agents  # noqa: E402
from mjx_infopower.agents import config as config_lib  # noqa: E402


def features(key, n: int, cfg: config_lib.AgentConfig) -> jax.Array:
  """[n, stoch + deter] features shaped like rssm.feature's: N(0, 1) stochastic, tanh deter."""
  ks, kd = jax.random.split(key)
  return jnp.concatenate([jax.random.normal(ks, (n, cfg.stoch)),
                          jnp.tanh(jax.random.normal(kd, (n, cfg.deter)))], -1)


def run(offset: float, agent: agents.Agent, updates: int, every: int, batch: int,
        signal_std: float, seed: int) -> list[dict]:
  cfg, net, opt = agent.config, agent.nets.value, agent.opt["value"]
  d = agent.feature_size
  k_init, k_dir, k_data = jax.random.split(jax.random.PRNGKey(seed), 3)
  params = net.init(k_init, jnp.zeros((1, d)))
  opt_state = opt.init(params)
  u = jax.random.normal(k_dir, (d,))
  z_ref = features(jax.random.PRNGKey(seed + 1), 4096, cfg)
  u = u * signal_std / jnp.std(z_ref @ u)               # s(z) = z @ u has std signal_std
  horizon_sum = float(sum(cfg.discount ** k for k in range(cfg.horizon)))
  tail = cfg.discount ** cfg.horizon
  fixed_mean = (offset * horizon_sum + float(jnp.mean(z_ref @ u))) / (1.0 - tail)

  def value(p, z):
    return net.apply(p, z)[..., 0]

  @jax.jit
  def step(params, opt_state, key):
    k1, k2 = jax.random.split(key)
    z, z_next = features(k1, batch, cfg), features(k2, batch, cfg)
    target = z @ u + offset * horizon_sum + tail * value(params, z_next)
    target = jax.lax.stop_gradient(target)
    loss, grads = jax.value_and_grad(
        lambda p: jnp.mean(0.5 * (value(p, z) - target) ** 2))(params)
    upd, opt_state = opt.update(grads, opt_state, params)
    return optax.apply_updates(params, upd), opt_state, loss, optax.global_norm(grads)

  @jax.jit
  def measure(params):
    v, s = value(params, z_ref), z_ref @ u
    r = jnp.corrcoef(v, s)[0, 1]
    return jnp.mean(v), r ** 2

  rows = []
  keys = jax.random.split(k_data, updates)
  for i in range(updates):
    params, opt_state, loss, gnorm = step(params, opt_state, keys[i])
    if (i + 1) % every == 0:
      mean_v, r2 = measure(params)
      rows.append({"offset": offset, "update": i + 1, "value_loss": float(loss),
                   "grad_norm": float(gnorm), "mean_v": float(mean_v),
                   "fixed_point_mean": fixed_mean, "r2_signal": float(r2)})
      print(f"  c={offset:+.2f} update {i + 1:5d}: loss {float(loss):9.2f}  grad norm "
            f"{float(gnorm):8.1f}  mean V {float(mean_v):8.1f} (fixed point {fixed_mean:.0f})  "
            f"R^2(V, s) {float(r2):.3f}", flush=True)
  return rows


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--offsets", type=float, nargs="+", default=[0.0, -0.919, -5.514],
                 help="constant per-step bonus c (0: dreamer / centred; -0.919 x action dims)")
  p.add_argument("--updates", type=int, default=5000)
  p.add_argument("--every", type=int, default=250)
  p.add_argument("--batch", type=int, default=1024, help="features per update")
  p.add_argument("--signal-std", type=float, default=5.0)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--out", default=None, help="JSON file for the rows")
  outputs.add_overwrite_flag(p)
  a = p.parse_args(argv)
  outputs.check_new(p, a, a.out)
  if min(a.updates, a.every) < 1 or a.batch < 2 or a.signal_std <= 0:
    p.error("need --updates and --every >= 1, --batch >= 2 and --signal-std > 0")
  agent = agents.make()   # the default variant's value net, optimiser, horizon and discount
  cfg = agent.config
  print(f"value net {cfg.layers} x {cfg.units} ELU, Adam {cfg.value_lr}, clip {cfg.grad_clip}, "
        f"horizon {cfg.horizon}, discount {cfg.discount}; {jax.devices()[0].device_kind}")
  t0, rows = time.time(), []
  for c in a.offsets:
    rows += run(c, agent, a.updates, a.every, a.batch, a.signal_std, a.seed)
  print(f"{time.time() - t0:.0f} s")
  if a.out:
    with open(a.out, "w") as f:
      json.dump({"argv": sys.argv[1:], "device": jax.devices()[0].device_kind, "rows": rows}, f,
                indent=1)
    print("wrote", a.out)


if __name__ == "__main__":
  main()
