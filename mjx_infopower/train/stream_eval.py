"""Evaluation inside the collection stream (config `eval_in_stream`, with `collect_steps` > 0).

Why: an evaluation of its own (`evaluate.evaluate`) is L sequential agent steps; on a GPU each is
launch-bound (~11 ms, docs/PERF_NOTES.md forty-fourth session), so at one seed the ~100
evaluations of a 1M-step run cost ~9 minutes. The collection's tick is launch-bound too and costs
the same for 1 or 16 envs, so here the evaluation episodes are extra envs of the collection's own
vmapped `env.step`: nearly free.

Layout: the stream's env states (`RunState.stream["env"]`) are [K + G*N]: the K collection envs,
then G groups of N = `eval_episodes` eval envs on the test split of one `split="train+test"` env
(reset with `split=1`; its auto-resets keep it). `EvalStream` (`RunState.stream["eval"]`) holds
the rest of each group: the parameter snapshot, the actor carries, returns, agent steps, and
episode 0's rows (for `sim` and the mp4). G = `config.eval_groups`: evaluations overlap when one
takes longer than `eval_period`.

A group's life (the host loop, loop.py, drives it):
- `start` when an evaluation is due: the current parameters are snapshotted and the group's N
  envs reset from the keys `evaluate` uses (`program.eval_key(state.rng)` split N ways), so its
  episodes are the ones `evaluate` would run at that state;
- every tick of `collect` steps it with the snapshot's deterministic actions until each of its
  envs has taken L steps (then it idles: its envs step on with zero actions, unrecorded);
- `finish` (host-called once the group is `done`) computes `evaluate`'s results from its rows
  (`evaluate.summarise`) and frees it; `drain` ticks the eval envs alone until every running
  group is done (the end of a run, or an evaluation due while none is free).
The deterministic actor draws no random numbers and the collection envs' keys are the ones the
plain stream uses, so the training trajectory is the same with and without evaluations (tested;
to float rounding, as XLA vectorises the wider env step a little differently).
Cost per tick: one `act` over G*N envs more and G*N more envs in the one `env.step`; memory: G
parameter snapshots and G*(L+1) frames per seed.
"""

from __future__ import annotations

from typing import Any, Callable

import flax.struct
import jax
import jax.numpy as jnp

from mjx_infopower.train import evaluate
from mjx_infopower.train import rollout

TEST_SPLIT = 1   # `env.reset(..., split=TEST_SPLIT)` on a split="train+test" env: the test videos


@flax.struct.dataclass
class EvalStream:
  """The eval groups of one seed (their env states are in the stream's env states, after K)."""
  params: Any                 # the agent's params, [G, ...]: each group's snapshot
  carry: Any                  # actor carries [G, N, ...]
  action: jax.Array           # f32 [G, N, A]: the action of each env's current frame
  ep_return: jax.Array        # f32 [G, N]: return so far of each env's episode
  t: jax.Array                # int32 [G, N]: agent steps taken (L: the episode is complete)
  status: jax.Array           # int32 [G]: 0 free, 1 running (done: running and every t == L)
  iteration: jax.Array        # int32 [G]: RunState.iteration of the snapshot
  env_steps: jax.Array        # int32 [G]: RunState.env_steps of the snapshot
  ep0: dict                   # episode 0's rows, [G, L+1, ...] (replay layout, qpos and qvel)


def _where(mask: jax.Array, a, b):
  """Tree select: `mask` [d0..dk] broadcast over each leaf's trailing axes."""
  def pick(x, y):
    return jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim)), x, y)
  return jax.tree.map(pick, a, b)


def init(env, agent, params, rng, level, groups: int, episodes: int, episode_len: int):
  """(eval env states [G*N], EvalStream) with every group free; the snapshots hold `params` (so
  an idle group's actor computes on finite numbers)."""
  G, N, L = groups, episodes, episode_len
  s = jax.vmap(lambda k: env.reset(k, level=level, split=TEST_SPLIT))(jax.random.split(rng, G * N))
  a0, rows = jax.vmap(lambda x: rollout.first_frame(env, x))(s)
  ep0 = jax.tree.map(lambda r: jnp.zeros((G, L + 1) + r.shape[1:], r.dtype), rows)
  carry = jax.tree.map(lambda c: jnp.broadcast_to(c, (G, N) + c.shape), agent.init_carry())
  es = EvalStream(params=jax.tree.map(lambda p: jnp.broadcast_to(p, (G,) + p.shape), params),
                  carry=carry, action=a0.reshape(G, N, -1), ep_return=jnp.zeros((G, N), jnp.float32),
                  t=jnp.zeros((G, N), jnp.int32), status=jnp.zeros((G,), jnp.int32),
                  iteration=jnp.zeros((G,), jnp.int32), env_steps=jnp.zeros((G,), jnp.int32), ep0=ep0)
  return s, es


def start(env, agent, stream: dict, es: EvalStream, g, params, rng, level, iteration, env_steps,
          num_collect: int):
  """(stream, es) with group `g` (may be traced) restarted: `params` snapshotted, its N envs
  reset from `evaluate`'s keys for `rng` (= program.eval_key(state.rng)), episode 0's first row."""
  G, N = es.t.shape
  s0 = jax.vmap(lambda k: env.reset(jax.random.split(k)[0], level=level, split=TEST_SPLIT))(
      jax.random.split(rng, N))                     # evaluate -> rollout: k_reset, k_run = split(k)
  _, rows = jax.vmap(lambda x: rollout.first_frame(env, x))(s0)
  envs = jax.tree.map(lambda big, new: jax.lax.dynamic_update_slice_in_dim(big, new.astype(big.dtype),
                                                                          num_collect + g * N, 0),
                      stream["env"], s0)
  set_g = lambda buf, x: buf.at[g].set(jnp.asarray(x, buf.dtype))
  es = es.replace(
      params=jax.tree.map(set_g, es.params, params),
      carry=jax.tree.map(lambda b, c: b.at[g].set(jnp.broadcast_to(c, b.shape[1:])), es.carry,
                         agent.init_carry()),
      action=es.action.at[g].set(0.0), ep_return=es.ep_return.at[g].set(0.0), t=es.t.at[g].set(0),
      status=es.status.at[g].set(1), iteration=set_g(es.iteration, iteration),
      env_steps=set_g(es.env_steps, env_steps),
      ep0=jax.tree.map(lambda b, r: b.at[g, 0].set(r[0].astype(b.dtype)), es.ep0, rows))
  return {**stream, "env": envs}, es


def _act(agent, es: EvalStream, s_eval, episode_len: int):
  """(carries, actions [G, N, A], active [G, N]) of the eval envs' states `s_eval` [G*N]: each
  group's snapshot, deterministic; zero actions where the group is free or its episode complete."""
  G, N = es.t.shape
  obs = s_eval.obs.reshape(G, N, *s_eval.obs.shape[1:])
  first = s_eval.info["first"].reshape(G, N)
  no_key = jax.random.PRNGKey(0)            # the deterministic actor's key argument: it draws nothing

  def group(params, carry, obs, prev, first):
    return jax.vmap(lambda c, o, p, f: agent.act(params, c, o, p, f, no_key, explore=False))(
        carry, obs, prev, first)
  carry, action = jax.vmap(group)(es.params, es.carry, obs, es.action, first)
  active = (es.status[:, None] == 1) & (es.t < episode_len)
  return carry, jnp.where(active[..., None], jnp.clip(action, -1.0, 1.0), 0.0), active


def _record(es: EvalStream, s_eval, carry, action, active) -> EvalStream:
  """`es` after the eval envs stepped to `s_eval` [G*N] with `action`: returns, steps, carries and
  episode 0's row (where active)."""
  G, N = es.t.shape
  t = jnp.where(active, es.t + 1, es.t)
  reward = jnp.asarray(s_eval.reward, jnp.float32).reshape(G, N)
  rows = rollout.frame(jax.tree.map(lambda x: x.reshape(G, N, *x.shape[1:])[:, 0], s_eval), action[:, 0])

  def write(buf, row, i, on):   # rows of a complete or free group are rewritten unchanged
    old = jax.lax.dynamic_index_in_dim(buf, i, 0, keepdims=False)
    return jax.lax.dynamic_update_index_in_dim(buf, jnp.where(on, row.astype(buf.dtype), old), i, 0)
  ep0 = jax.tree.map(lambda b, r: jax.vmap(write)(b, r, t[:, 0], active[:, 0]), es.ep0, rows)
  return es.replace(carry=_where(active, carry, es.carry),
                    action=jnp.where(active[..., None], action, es.action),
                    ep_return=jnp.where(active, es.ep_return + reward, es.ep_return), t=t, ep0=ep0)


def collect(env, agent, act_fn: Callable, stream: dict, es: EvalStream, rng, n_ticks: int,
            episode_len: int, action_repeat: int, num_collect: int):
  """`rollout.stream` for the K = `num_collect` collection envs (the same keys, ticks and rows as
  `vmap(rollout.stream)` over `split(rng, K)`), with the eval envs stepped in the same vmapped
  `env.step` -> (stream, es, rows [K, n_ticks, ...], finished [K, n_ticks], env_steps [K])."""
  K, L = num_collect, episode_len
  keys = jax.vmap(lambda k: jax.random.split(k, n_ticks))(jax.random.split(rng, K))   # [K, n, 2]

  def tick(c, key):                       # key [K, 2]
    st, es = c
    s = st["env"]
    ended = rollout.tick_ended(s.done[:K], st["t"], L)
    s = s.replace(done=s.done.at[:K].set(jnp.where(ended, jnp.ones_like(s.done[:K]), s.done[:K])))
    carry, action = jax.vmap(act_fn)(st["carry"], s.obs[:K], st["action"], s.info["first"][:K], key)
    action = rollout.tick_action(ended, action)
    s_eval = jax.tree.map(lambda x: x[K:], s)
    e_carry, e_action, active = _act(agent, es, s_eval, L)
    G, N = es.t.shape
    actions = jnp.concatenate([action, e_action.reshape(G * N, -1)])
    s = jax.vmap(env.step)(s, actions)
    rows = jax.tree.map(lambda x: x[:K], rollout.frame(s, actions))
    finished, ep_return, t = rollout.tick_counts(ended, st["ep_return"], st["t"], s.reward[:K])
    es = _record(es, jax.tree.map(lambda x: x[K:], s), e_carry, e_action, active)
    st = {"env": s, "carry": carry, "action": action, "ep_return": ep_return, "t": t}
    return (st, es), (rows, finished)

  (stream, es), (rows, finished) = jax.lax.scan(tick, (stream, es), jnp.swapaxes(keys, 0, 1))
  rows = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), rows)            # [K, n, ...]
  resets = jnp.sum(rows["first"].astype(jnp.int32), axis=1)
  return stream, es, rows, finished.T, (n_ticks - resets) * action_repeat


def drain(env, agent, stream: dict, es: EvalStream, episode_len: int, num_collect: int):
  """(stream, es) after ticking the eval envs alone until every running group's episodes are
  complete (at most L ticks; the collection envs stay where they are)."""
  K, L = num_collect, episode_len
  s_eval = jax.tree.map(lambda x: x[K:], stream["env"])

  def tick(c, _):
    s, es = c
    carry, action, active = _act(agent, es, s, L)
    G, N = es.t.shape
    s = jax.vmap(env.step)(s, action.reshape(G * N, -1))
    return (s, _record(es, s, carry, action, active)), None

  def more(c):
    _, es = c
    return jnp.any((es.status[:, None] == 1) & (es.t < L))

  s_eval, es = jax.lax.while_loop(more, lambda c: tick(c, None)[0], (s_eval, es))
  envs = jax.tree.map(lambda a, b: jnp.concatenate([a[:K], b]), stream["env"], s_eval)
  return {**stream, "env": envs}, es


def done(status, t, episode_len: int):
  """bool [..., G] (host or device arrays): the groups whose episodes are all complete."""
  return (status == 1) & (t >= episode_len).all(axis=-1)


def finish(cfg, env, agent, es: EvalStream, g, episode_len: int):
  """(es with group `g` freed, `evaluate`'s results of its episodes plus `eval/iteration` and
  `eval/env_steps`, the snapshot's)."""
  ep = jax.tree.map(lambda x: x[g], es.ep0)
  params = jax.tree.map(lambda x: x[g], es.params)
  out = evaluate.summarise(cfg, env, agent, params, ep, es.ep_return[g], episode_len)
  out["eval/iteration"], out["eval/env_steps"] = es.iteration[g], es.env_steps[g]
  return es.replace(status=es.status.at[g].set(0)), out
