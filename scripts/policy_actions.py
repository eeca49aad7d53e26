"""What a checkpointed policy does on one episode: action saturation, the reward model's fit, and
how long the task's reward lasts. A diagnostic for runs that do not learn (docs/PERF_NOTES.md).

  python scripts/policy_actions.py --logdir runs/x [--checkpoint 10] [--seed-index 0] [--out a.json]

For the deterministic policy (the eval's) and the exploring one (collection's), on one episode of
the run's train env: mean |action|, the share of actions at the bounds (|a| > 0.95), the first
actions, the episode's return, the number of rewarded steps, the first unrewarded step, and the
correlation between the real rewards and the reward model's predictions on the posterior latents
of the same episode.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from mjx_infopower import outputs  # noqa: E402
from mjx_infopower.train import eval_cli, program, rollout, sharding  # noqa: E402


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--logdir", required=True)
  p.add_argument("--checkpoint", default="latest", help="iteration, or 'latest'")
  p.add_argument("--seed-index", type=int, default=0, help="which of the run's seeds")
  p.add_argument("--episode-seed", type=int, default=7, help="PRNG seed of the episode")
  p.add_argument("--out", default=None, help="also write the results as JSON here")
  outputs.add_overwrite_flag(p)
  args = p.parse_args(argv)
  outputs.check_new(p, args, args.out)

  path, meta = eval_cli.checkpoint_path(args.logdir, args.checkpoint)
  cfg = eval_cli.run_config(path, meta)
  if not 0 <= args.seed_index < cfg.seeds:
    p.error(f"--seed-index {args.seed_index} is out of range: the run has {cfg.seeds} seed(s)")
  env = program.make_env(cfg, program.collect_split(cfg))
  agent = program.make_agent(cfg, env)
  state = eval_cli.restore_policy(path, cfg, env, program.make_env(cfg, "test"), agent,
                                  sharding.make_mesh(cfg.seeds))
  params = jax.tree.map(lambda x: x[args.seed_index], state["params"])
  L = cfg.episode_len(env.episode_length)
  level = jnp.int32(eval_cli.seed_levels(cfg)[args.seed_index])

  results = {"checkpoint": os.path.abspath(path), "env_steps": int(meta["env_steps"]),
             "task": cfg.task, "variant": cfg.variant}
  for explore in (False, True):
    def act(carry, obs, prev_action, first, key, explore=explore):
      return agent.act(params, carry, obs, prev_action, first, key, explore=explore)
    episode = jax.jit(lambda k: rollout.rollout(env, act, agent.init_carry(), k, L, level))
    traj = episode(jax.random.PRNGKey(args.episode_seed))
    batch = {k: traj[k][None] for k in ("obs", "action", "reward", "first")}
    feat = agent.latents(params, batch)[0]
    predicted = np.asarray(agent.nets.reward.apply(params["model"]["reward"], feat)[..., 0])[1:]
    a = np.asarray(traj["action"][1:])                    # [L, A]: the actions taken
    r = np.asarray(traj["reward"][1:])                    # [L]: the rewards they got
    rewarded = r > 0
    res = {
        "return": float(r.sum()), "mean_abs_action": float(np.abs(a).mean()),
        "share_at_bounds": float(np.mean(np.abs(a) > 0.95)), "mean_action": a.mean(0).tolist(),
        "first_actions": np.round(a[:10].astype(np.float64), 2).tolist(), "rewarded_steps": int(rewarded.sum()),
        "first_unrewarded_step": int(np.argmin(rewarded)) if not rewarded.all() else L,
        "reward_mean": float(r.mean()), "predicted_reward_mean": float(predicted.mean()),
        "reward_corr": float(np.corrcoef(r, predicted)[0, 1]) if r.std() > 0 else float("nan"),
    }
    results["explore" if explore else "deterministic"] = res
    print(f"[{'explore' if explore else 'deterministic'}] return {res['return']:.0f}, rewarded steps "
          f"{res['rewarded_steps']} (first unrewarded: {res['first_unrewarded_step']}); |a| mean "
          f"{res['mean_abs_action']:.3f}, at bounds {res['share_at_bounds']:.1%}; reward model: mean "
          f"{res['predicted_reward_mean']:.3f} vs real {res['reward_mean']:.3f}, corr {res['reward_corr']:.3f}")
    print(f"  first actions: {res['first_actions']}", flush=True)
  if args.out:
    with open(args.out, "w") as f:
      json.dump(results, f, indent=1)
  return 0


if __name__ == "__main__":
  sys.exit(main())
