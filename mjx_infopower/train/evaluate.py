"""Evaluation: deterministic policy on the test split of the videos, return and behavioural similarity.

`evaluate(...)` runs `eval_episodes` episodes in parallel on the eval env (made with
`split="test"`: the 50 held-out videos, paper appendix "Description of the distractors"), with the
agent's deterministic action (`explore=False`), and reports:
- `eval/return`: mean episodic return over the episodes;
- `sim`: the paper's behavioural similarity (section 4.2, appendix "Behavioral Similarity metric
  details") between `sim_points` posterior latents of episode 0 and the matching simulator states
  (`qpos`, see below), evenly spaced over the episode, computed on device by `similarity.py`;
- `frames`: uint8 [L+1, H, W, 3], what the agent saw in episode 0 (for the run's mp4).

Choice of c and of the state features: `sim_c = 0` (default) passes `c=None` to
`similarity.behavioural_similarity`, i.e. the ridge width is the larger rescaled diameter of the
two graphs, the smallest c that never clips, which makes the metric parameter-free and linear in
the distance error (similarity.py explains why; the paper only says "c is a large number");
`--sim-c` fixes a width in units of the shortest edge instead. The ground-truth vertices are
`qpos` ("the positions of the joints", paper appendix); `--sim-state qpos+qvel` adds velocities;
`--sim-state qpos-local` drops the root's horizontal position where the camera tracks the agent
(walker, cheetah, hopper, quadruped: `similarity.untracked_root_qpos`), which the pixels do not
show and which, growing over a walk or run episode, otherwise dominates the state graph.
Cost: one episode of env steps per eval episode plus one `agent.latents` pass over L+1 frames and
an O(n^2) distance computation (n = sim_points) inside the similarity metric.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_infopower.train import rollout
from mjx_infopower.train import similarity


def sim_indices(n_frames: int, n_points: int) -> np.ndarray:
  """Static, evenly spaced frame indices (distinct) for the similarity graph."""
  n = min(n_points, n_frames)
  return np.unique(np.linspace(0, n_frames - 1, n).round().astype(np.int32))


def sim_states(cfg, env, qpos: jax.Array, qvel: jax.Array) -> jax.Array:
  """The similarity graph's ground-truth vertices [n, S] from qpos [n, nq], qvel [n, nv], as
  `cfg.sim_state` says (qpos | qpos+qvel | qpos-local)."""
  exclude = (similarity.untracked_root_qpos(env.mj_model, env.camera)
             if cfg.sim_state == "qpos-local" else ())
  return similarity.state_features(qpos, qvel if cfg.sim_state == "qpos+qvel" else None, exclude)


def evaluate(cfg, eval_env, agent, params, rng, level, episode_len: int,
             per_episode: bool = False) -> dict:
  """Returns dict of scalars `eval/return`, `sim`, and `frames` uint8 [L+1, H, W, 3]; with
  `per_episode` also `eval/episode_returns` [eval_episodes]."""
  def act(carry, obs, prev_action, first, key):
    return agent.act(params, carry, obs, prev_action, first, key, explore=False)

  keys = jax.random.split(rng, cfg.eval_episodes)
  traj = jax.vmap(lambda k: rollout.rollout(eval_env, act, agent.init_carry(), k, episode_len, level))(keys)
  ep = jax.tree.map(lambda x: x[0], traj)                           # episode 0, [L+1, ...]
  return summarise(cfg, eval_env, agent, params, ep, traj["reward"].sum(axis=1), episode_len,
                   per_episode)


def summarise(cfg, eval_env, agent, params, ep: dict, returns: jax.Array, episode_len: int,
              per_episode: bool = False) -> dict:
  """`evaluate`'s results from episode 0's rows `ep` ([L+1, ...] in replay layout, with qpos and
  qvel) and every episode's return `returns` [eval_episodes] (also stream_eval.py's)."""
  batch = {k: ep[k][None] for k in ("obs", "action", "reward", "first")}
  latents = agent.latents(params, batch)[0]                        # [L+1, D]
  assert latents.shape[0] == episode_len + 1, (latents.shape, episode_len + 1)
  idx = sim_indices(episode_len + 1, cfg.sim_points)
  states = sim_states(cfg, eval_env, ep["qpos"][idx], ep["qvel"][idx])                # [n, S]
  lat = latents[idx].astype(jnp.float32)                                             # [n, D]
  c = float(cfg.sim_c) if cfg.sim_c > 0 else None
  out = {
      "eval/return": returns.mean(),
      "sim": similarity.behavioural_similarity(lat, states, c),
      "frames": ep["obs"],
  }
  if per_episode:
    out["eval/episode_returns"] = returns
  return out
