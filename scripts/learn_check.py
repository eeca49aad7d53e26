"""Does an agent variant learn at all? A 2-core-CPU check in about 30 s per run, before spending
GPU time on a DMC task (docs/PERF_NOTES.md, "point-mass check").

The env is the training program's test fake (tests/test_train_fakes.FakeEnv): a point mass on a
line drawn as a bright column in a 16x16 image, reward exp(-pos^2) per step, 50-step episodes, so
an episode's return is at most 50 and a policy that does not steer gets ~0-5. The agent is the
real one (agents.make) at small sizes, trained by the real program (train.program.make_train):
5 random prefill episodes, then ITERS iterations of 25 updates (B=16, T=16) and one episode.

  python scripts/learn_check.py --variant infopower-nwj --seeds 0,1,2 --set lambda_max=10

prints the eval return (4 deterministic episodes) every 5 iterations per seed, and a final table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from mjx_infopower import agents  # noqa: E402
from mjx_infopower import outputs  # noqa: E402
from mjx_infopower.train import cli, config, program  # noqa: E402
from tests.test_train_fakes import FakeEnv  # noqa: E402

SMALL = dict(encoder_channels=(16, 32), deter=32, stoch=8, rssm_hidden=32, units=64, layers=2,
             critic_dim=8, horizon=10)


def run(variant: str, seed: int, iters: int, overrides: dict, log=print) -> list[float]:
  """Eval returns after every 5th iteration (and the last) of one seed."""
  cfg = config.load("debug", image_size=16, env_steps=10**6, episode_steps=0, prefill_episodes=5,
                    updates_per_iter=25, batch_size=16, seq_len=16, eval_every=10**6,
                    sim_points=5, seeds=1, eval_episodes=4, seed=seed)
  env = FakeEnv(image_size=16, episode_length=50, action_size=1)
  agent = agents.make(variant, obs_shape=(16, 16, 3), action_size=1, **{**SMALL, **overrides})
  init_fn, iteration_fn, eval_fn = program.make_train(
      cfg, env, FakeEnv(image_size=16, episode_length=50, action_size=1), agent)
  hp = jax.tree.map(lambda x: x[0], program.per_seed_hparams(cfg))
  state = jax.jit(init_fn)(program.seed_keys(cfg)[0], hp)
  it, ev = jax.jit(iteration_fn), jax.jit(eval_fn)
  out, t0 = [], time.time()
  for i in range(iters):
    state, m = it(state)
    if i % 5 == 4 or i == iters - 1:
      out.append(float(ev(state)["eval/return"]))
      log(f"  {variant} seed {seed} iter {i + 1}: eval {out[-1]:.1f}  train {float(m['train/return']):.1f}"
          f"  lambda {float(m['dual/lambda']):.2f}  I(O;Z) {float(m.get('mi/obs', float('nan'))):.2f}  KL {float(m['loss/kl']):.2f}  imagined return {float(m['behavior/return']):.2f}"
          f"  ({time.time() - t0:.0f} s)", flush=True)
  return out


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--variant", default="infopower-nwj")
  p.add_argument("--seeds", default="0")
  p.add_argument("--iters", type=int, default=30)
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="AgentConfig override, value parsed as JSON")
  p.add_argument("--out", default="")
  outputs.add_overwrite_flag(p)
  a = p.parse_args(argv)
  outputs.check_new(p, a, a.out)
  overrides = cli.parse_overrides(a.set)
  rows = {int(s): run(a.variant, int(s), a.iters, overrides) for s in a.seeds.split(",")}
  last = [r[-1] for r in rows.values()]
  print(f"\n| variant | overrides | seeds | eval return at iteration {a.iters} | mean |")
  print("|---|---|---|---|---|")
  print(f"| {a.variant} | {overrides or '-'} | {a.seeds} | {', '.join(f'{x:.1f}' for x in last)} "
        f"| {np.mean(last):.1f} |")
  if a.out:
    with open(a.out, "w") as f:
      json.dump({"variant": a.variant, "overrides": overrides, "iters": a.iters,
                 "evals": {str(k): v for k, v in rows.items()}}, f, indent=1)


if __name__ == "__main__":
  main()
