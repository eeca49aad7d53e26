"""Does an agent variant learn at all? A 2-core-CPU check in about 30 s per run, before spending
GPU time on a DMC task (docs/PERF_NOTES.md, "point-mass check").

The env is the training program's test fake (tests/test_train_fakes.FakeEnv): a point mass on a
line drawn as a bright column in a 16x16 image, reward exp(-pos^2) per step, 50-step episodes, so
an episode's return is at most 50 and a policy that does not steer gets ~0-5. The agent is the
real one (agents.make) at small sizes, trained by the real program (train.program.make_train):
5 random prefill episodes, then ITERS iterations of 25 updates (B=16, T=16) and one episode.

  python scripts/learn_check.py --variant infopower-nwj --seeds 0,1,2 --set lambda_max=10

prints the eval return (4 deterministic episodes) every 5 iterations per seed, and a final table.

`--env cartpole-balance` (or another cartpole task) keeps the real MJX cartpole physics, reward,
action repeat 2 and initial states, but replaces the pixels with a 16x16 *state image*
(CartpoleStateImage: cart position, sin of the pole angle, and both velocities as bright columns
in four bands of rows, the pole's upright flag in the green channel). It separates the RL half of
the pipeline (replay, RSSM dynamics, imagination, actor-critic) from learning a representation of
real frames: 250-agent-step episodes (return at most 500), 50 updates (B=16, T=32) per
iteration, eval (2 episodes) every 3 iterations; ~20 s per iteration on 2 CPU cores.

  python scripts/learn_check.py --env cartpole-balance --variant dreamer --iters 40
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from mjx_infopower import agents  # noqa: E402
from mjx_infopower import outputs  # noqa: E402
from mjx_infopower.train import cli, config, program  # noqa: E402
from tests.test_train_fakes import FakeEnv  # noqa: E402

SMALL = dict(encoder_channels=(16, 32), deter=32, stoch=8, rssm_hidden=32, units=64, layers=2,
             critic_dim=8, horizon=10)
# --env cartpole-*: a little larger (cartpole's dynamics are richer), Dreamer's horizon 15
CARTPOLE_SMALL = dict(encoder_channels=(16, 32), deter=64, stoch=16, rssm_hidden=64, units=100,
                      layers=2, critic_dim=32)


class CartpoleStateImage:
  """A cartpole task of envs.make (real physics, reward and resets) whose observation is a 16x16
  uint8 image of its state: four bands of 4 rows, each a bright column at (tanh(x) + 1) / 2 of
  the width for x = cart position / 1, sin(pole angle) / 0.5, cart velocity / 2 and pole angular
  velocity / 4; the green channel is dark where the pole points down (cos(angle) <= 0)."""
  SIZE = 16

  def __init__(self, task: str):
    from mjx_infopower import envs  # the MJX import is slow; only this mode needs it
    if not task.startswith("cartpole-"):
      raise ValueError(f"--env {task!r}: expected point-mass or a cartpole task such as "
                       "cartpole-balance (the state image is defined for cartpole only)")
    self.inner = envs.make(task, image_size=self.SIZE, action_repeat=2)
    self.episode_length, self.action_size = self.inner.episode_length, self.inner.action_size
    self.mj_model, self.camera = self.inner.mj_model, self.inner.camera

  def _image(self, state):
    q, v = state.info["qpos"], state.info["qvel"]
    vals = jnp.stack([q[0] / 1.0, jnp.sin(q[1]) / 0.5, v[0] / 2.0, v[1] / 4.0])
    pos = (jnp.tanh(vals) + 1) / 2 * (self.SIZE - 1)
    cols = jnp.arange(self.SIZE)
    bands = jnp.clip(255 - 90 * jnp.abs(cols[None, :] - pos[:, None]), 0, 255)   # [4, S]
    img = jnp.repeat(bands, self.SIZE // 4, axis=0)                               # [S, S]
    return jnp.stack([img, img * (jnp.cos(q[1]) > 0), img], -1).astype(jnp.uint8)

  def reset(self, rng, level=None):
    s = self.inner.reset(rng, level=level)
    return s.replace(obs=self._image(s))

  def step(self, state, action):
    s = self.inner.step(state, action)
    return s.replace(obs=self._image(s))

  def render(self, state):
    return {"rgb": state.obs, "segmentation": jnp.zeros(state.obs.shape[:2], jnp.int32)}


def run(variant: str, seed: int, iters: int, overrides: dict, log=print,
        env_name: str = "point-mass", train_overrides: dict | None = None,
        eval_every: int = 0) -> list[float]:
  """Eval returns after every 5th (cartpole: 3rd; or `eval_every`th) iteration (and the last) of
  one seed. `train_overrides` replace the TrainConfig fields set here (e.g. envs_per_seed)."""
  if env_name == "point-mass":
    sizes = dict(image_size=16, env_steps=10**6, episode_steps=0, prefill_episodes=5,
                 updates_per_iter=25, batch_size=16, seq_len=16, eval_every=10**6,
                 sim_points=5, seeds=1, eval_episodes=4, seed=seed)
    env = eval_env = FakeEnv(image_size=16, episode_length=50, action_size=1)
    small, every = SMALL, 5
  else:
    sizes = dict(image_size=16, replay_capacity=30_000, episode_steps=250,
                 prefill_episodes=5, updates_per_iter=50, batch_size=16, seq_len=32,
                 eval_every=10**7, sim_points=5, seeds=1, eval_episodes=2, seed=seed)
    env = eval_env = CartpoleStateImage(env_name)
    small, every = CARTPOLE_SMALL, 3
  every = eval_every or every
  cfg = config.load("debug", **{**sizes, **(train_overrides or {})})
  agent = agents.make(variant, obs_shape=(16, 16, 3), action_size=env.action_size,
                      **{**small, **overrides})
  init_fn, iteration_fn, eval_fn = program.make_train(cfg, env, eval_env, agent)
  hp = jax.tree.map(lambda x: x[0], program.per_seed_hparams(cfg))
  state = jax.jit(init_fn)(program.seed_keys(cfg)[0], hp)
  it, ev = jax.jit(iteration_fn), jax.jit(eval_fn)
  out, t0 = [], time.time()
  for i in range(iters):
    state, m = it(state)
    if i % every == every - 1 or i == iters - 1:
      out.append(float(ev(state)["eval/return"]))
      log(f"  {variant} seed {seed} iter {i + 1}: eval {out[-1]:.1f}  train {float(m['train/return']):.1f}"
          f"  lambda {float(m['dual/lambda']):.2f}  I(O;Z) {float(m.get('mi/obs', float('nan'))):.2f}  KL {float(m['loss/kl']):.2f}  imagined return {float(m['behavior/return']):.2f}"
          f"  log q(a) {float(m.get('loss/inverse', float('nan'))):.2f}"
          f"  ({time.time() - t0:.0f} s)", flush=True)
  return out


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--variant", default="infopower-nwj")
  p.add_argument("--env", default="point-mass",
                 help="point-mass (the test fake) or a cartpole task with a state image")
  p.add_argument("--seeds", default="0")
  p.add_argument("--iters", type=int, default=30)
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="AgentConfig override, value parsed as JSON")
  p.add_argument("--train-set", action="append", default=[], metavar="KEY=VALUE",
                 help="TrainConfig override, e.g. envs_per_seed=4 (with updates_per_iter=200: "
                      "the same updates per env step, 4 episodes per policy change)")
  p.add_argument("--eval-every", type=int, default=0,
                 help="evaluate every N iterations (0: 5, or 3 for cartpole)")
  p.add_argument("--out", default="")
  outputs.add_overwrite_flag(p)
  a = p.parse_args(argv)
  if a.eval_every < 0:
    p.error(f"--eval-every must be >= 0 (0 = the default schedule), got {a.eval_every}")
  outputs.check_new(p, a, a.out)
  overrides = cli.parse_overrides(a.set)
  train_overrides = cli.parse_overrides(a.train_set, flag="--train-set")
  rows = {int(s): run(a.variant, int(s), a.iters, overrides, env_name=a.env,
                      train_overrides=train_overrides, eval_every=a.eval_every)
          for s in a.seeds.split(",")}
  last = [r[-1] for r in rows.values()]
  print(f"\n| env | variant | overrides | seeds | eval return at iteration {a.iters} | mean |")
  print("|---|---|---|---|---|---|")
  print(f"| {a.env} | {a.variant} | {overrides or '-'} | {a.seeds} | {', '.join(f'{x:.1f}' for x in last)} "
        f"| {np.mean(last):.1f} |")
  if a.out:
    with open(a.out, "w") as f:
      json.dump({"env": a.env, "variant": a.variant, "overrides": overrides,
                 "train_overrides": train_overrides, "eval_every": a.eval_every, "iters": a.iters,
                 "evals": {str(k): v for k, v in rows.items()}}, f, indent=1)


if __name__ == "__main__":
  main()
