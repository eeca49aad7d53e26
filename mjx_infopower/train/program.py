"""The training program: paper Algorithm 1 as three pure functions of one pytree, vmappable over seeds.

`make_train(config, env, eval_env, agent) -> (init_fn, iteration_fn, eval_fn)`:
- `init_fn(rng, hparams) -> RunState`: agent init, per-seed hyperparameters, empty replay, and the
  prefill with `prefill_episodes` random-action episodes ("Initialize dataset D with random
  episodes").
- `iteration_fn(state) -> (state, metrics)`: `updates_per_iter` updates on batches sampled from the
  replay (model learning + behaviour learning inside `agent.update`), then one episode per env with
  the current exploring policy ("Environment interaction"), inserted into the replay. With
  `collect_steps` > 0 the K envs instead run on across iterations (`RunState.stream`), each
  `collect_steps` ticks per iteration into its own ring of the replay (replay.py's streams), and
  `train/return` is the mean return of the episodes that ended in the iteration (NaN if none did).
- `eval_fn(state) -> metrics`: deterministic policy on `eval_env` (the test split of the videos),
  mean episodic return, the behavioural-similarity metric and the frames of episode 0.
- With `eval_in_stream` (and `collect_steps`), the same evaluations instead run as extra envs of
  the stream, in the collection's own env step (stream_eval.py): `make_phases` adds
  eval_start / eval_finish / eval_drain, and the collection env is a split="train+test" one.

Everything per seed lives in `RunState`; `jax.jit(jax.vmap(iteration_fn))` runs all seeds as one
program (loop.py adds sharding). Evaluation draws its randomness from `fold_in(state.rng, ...)`
without advancing `state.rng`, so evaluating (or not) never changes the training trajectory.
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from mjx_infopower.train import config as config_lib
from mjx_infopower.train import evaluate
from mjx_infopower.train import replay
from mjx_infopower.train import rollout as rollout_lib
from mjx_infopower.train import stream_eval

_EVAL_SALT = 0x5EED  # fold_in constant for evaluation keys


def eval_key(rng: jax.Array) -> jax.Array:
  """The evaluation key of a RunState's `rng` (eval_fn's, and `mjx-infopower eval`'s default)."""
  return jax.random.fold_in(rng, _EVAL_SALT)


@flax.struct.dataclass
class RunState:
  """One seed's whole training state (vmapped: every leaf gains a leading seed axis)."""
  agent: Any                  # the agent's TrainState (params, optimiser states, dual variable, ...)
  replay: replay.ReplayState
  rng: jax.Array              # uint32 [2] PRNGKey
  iteration: jax.Array        # int32 []: iterations done
  env_steps: jax.Array        # int32 []: env (physics-control) steps taken, prefill included
  level: jax.Array            # int32 []: distractor level of this seed (traced, see set_level)
  stream: Any = None          # collect_steps > 0: the K envs' states, actor carries, last actions
                              # and running returns, [K, ...] (rollout.stream); None otherwise.
                              # eval_in_stream: the env states are [K + G*N], the eval envs last,
                              # and "eval" holds their groups (stream_eval.EvalStream); a key of
                              # the dict, so the state of a run without it is as it always was
                              # (older checkpoints keep loading)


# config.per_seed names -> TrainState field names of the agent (docs/INTERFACES.md: traced leaves)
HPARAM_FIELDS = {"empowerment_weight": "emp_weight", "c0": "c0"}


def apply_hparams(agent_state, hparams: dict[str, jax.Array]):
  """Sets per-seed traced hyperparameters (empowerment weight, c0) in the agent's TrainState."""
  for key, value in hparams.items():
    field = HPARAM_FIELDS.get(key, key)
    if not hasattr(agent_state, field):
      raise ValueError(f"per-seed hyperparameter {key!r} is not a traced leaf of this agent's "
                       f"TrainState (no field {field!r})")
    old = jnp.asarray(getattr(agent_state, field))
    agent_state = agent_state.replace(**{field: jnp.asarray(value, old.dtype).reshape(old.shape)})
  return agent_state


def make_env(cfg: config_lib.TrainConfig, split: str):
  """The env of the config (train split for collection, test split for evaluation; "train+test"
  for collection with `eval_in_stream`, whose eval envs use its test split)."""
  from mjx_infopower import envs
  return envs.make(cfg.task, image_size=cfg.image_size, action_repeat=cfg.action_repeat,
                   distractor=None if cfg.distractor == "none" else cfg.distractor,
                   video_dir=cfg.video_dir or None, level=cfg.level, grayscale=cfg.grayscale,
                   split=split, distractor_options=(
                       (("agent_fraction", cfg.agent_fraction),) if cfg.distractor == "natural" else ()))


def make_agent(cfg: config_lib.TrainConfig, env):
  from mjx_infopower import agents
  return agents.make(cfg.variant, obs_shape=(cfg.image_size, cfg.image_size, 3),
                     action_size=env.action_size, **cfg.agent_overrides())


def make_train(cfg: config_lib.TrainConfig, env=None, eval_env=None, agent=None):
  """Returns (init_fn, iteration_fn, eval_fn) for one seed; all pure, jittable and vmappable.

  env / eval_env / agent default to the config's (train split, or both with `eval_in_stream`;
  test split; cfg.variant)."""
  env = env if env is not None else make_env(cfg, collect_split(cfg))
  eval_env = eval_env if eval_env is not None else make_env(cfg, "test")
  agent = agent if agent is not None else make_agent(cfg, env)
  phases = make_phases(cfg, env, eval_env, agent)
  return phases["init"], phases["iteration"], phases["eval"]


def collect_split(cfg: config_lib.TrainConfig) -> str:
  """The distractor split of the collection env: "train", or "train+test" with eval_in_stream."""
  return "train+test" if cfg.eval_in_stream else "train"


def make_train_with_constants(cfg: config_lib.TrainConfig, env, eval_env, agent):
  """(constants, init_fn, iteration_fn, eval_fn): `make_train`'s functions, each taking the envs'
  large static arrays (the distractor videos of both splits) as a first argument `constants`,
  unbatched, instead of closing over them. Jitted that way, the videos are an input of the
  executable rather than a constant compiled into it (docs/PERF_NOTES.md, sixteenth session)."""
  constants, phases = make_phases_with_constants(cfg, env, eval_env, agent)
  return constants, phases["init"], phases["iteration"], phases["eval"]


def make_phases_with_constants(cfg: config_lib.TrainConfig, env, eval_env, agent):
  """(constants, phases): every phase of `make_phases` in the form `fn(constants, *args)` (see
  `make_train_with_constants`), the phases built inside the trace from the envs given the traced
  constants."""
  constants = {"train": env_constants(env), "eval": env_constants(eval_env)}
  names = tuple(make_phases(cfg, env, eval_env, agent))     # builds closures only; traces nothing

  def phase(name):
    def fn(c, *args):
      envs = with_env_constants(env, c["train"]), with_env_constants(eval_env, c["eval"])
      return make_phases(cfg, *envs, agent)[name](*args)
    fn.__name__ = fn.__qualname__ = f"{name}_fn"
    return fn
  return constants, {name: phase(name) for name in names}


def _hoists(env) -> bool:
  # the env's own class must define the pair: a wrapper forwarding attributes to its inner env
  # (brax's Wrapper.__getattr__) would otherwise hand back a copy of the inner env, unwrapped
  return hasattr(type(env), "constants") and hasattr(type(env), "with_constants")


def env_constants(env) -> dict:
  """`env.constants()` (PixelEnv: the distractor videos); {} for an env whose class lacks the
  constants / with_constants pair (it keeps its arrays closed over)."""
  return env.constants() if _hoists(env) else {}


def with_env_constants(env, constants: dict):
  """`env.with_constants(constants)`; an env whose class lacks the pair, as it is."""
  return env.with_constants(constants) if _hoists(env) else env


def make_phases(cfg: config_lib.TrainConfig, env, eval_env, agent) -> dict:
  """init / iteration / eval, plus the iteration's two halves `updates` and `collect` (each
  state -> (state, metrics), for timing them apart in scripts/bench_train.py); with
  `eval_in_stream` also eval_start state -> state, eval_finish state -> (state, metrics) and
  eval_drain state -> state (stream_eval.py)."""
  cfg.check()
  L = cfg.episode_len(env.episode_length)               # agent steps per episode
  K = cfg.envs_per_seed
  A = env.action_size
  capacity = cfg.capacity(env.episode_length)
  obs_shape = (cfg.image_size, cfg.image_size, 3)
  steps_per_iter = cfg.env_steps_per_iteration(env.episode_length)
  if L > env.episode_length:
    raise ValueError(f"episode_steps {L} exceeds the env's episode length {env.episode_length}")
  streaming = cfg.streaming
  if streaming:   # one ring of capacity / K frames per env; every env writes collect_steps a time
    P = cfg.prefill_ticks(env.episode_length)
    if cfg.collect_steps > capacity // K or P > capacity // K:
      raise ValueError(f"replay capacity {capacity} frames holds {capacity // K} per env, fewer than "
                       f"one iteration's collect_steps {cfg.collect_steps} or the prefill's {P}")
    if min(P, capacity // K) < cfg.seq_len:
      msg = (f"seq_len {cfg.seq_len} is longer than the {min(P, capacity // K)} frames per env the "
             "prefill leaves in the replay")
      if P < cfg.seq_len:   # each env's share of the prefill: ceil(prefill_episodes (L+1) / K) ticks
        frames, s1 = cfg.prefill_episodes * (L + 1), cfg.seq_len - 1
        msg += (f" ({cfg.prefill_episodes} prefill episodes of {L + 1} frames over {K} envs): use "
                f"prefill_episodes >= {s1 * K // (L + 1) + 1} or envs_per_seed <= {-(-frames // s1) - 1}")
      raise ValueError(msg)
  else:
    if K * (L + 1) > capacity:
      raise ValueError(f"replay capacity {capacity} frames is smaller than one iteration's "
                       f"{K * (L + 1)} frames (envs_per_seed x (episode steps + 1))")
    prefill_frames = cfg.prefill_rounds() * K * (L + 1)
    if min(prefill_frames, capacity) < cfg.seq_len:
      raise ValueError(f"seq_len {cfg.seq_len} is longer than the {min(prefill_frames, capacity)} "
                       "frames the prefill leaves in the replay")

  def collect(act_fn, carry0, rng, level):
    """K episodes in parallel -> (replay rows [K*(L+1), ...], mean episodic return)."""
    traj = jax.vmap(lambda k: rollout_lib.rollout(env, act_fn, carry0, k, L, level))(jax.random.split(rng, K))
    rows = {k: traj[k].reshape(K * (L + 1), *traj[k].shape[2:]) for k in replay.FIELDS}
    return rows, traj["reward"].sum(axis=1).mean()

  in_stream = cfg.eval_in_stream
  G = cfg.eval_groups(env.episode_length) if in_stream else 0

  def collect_stream(st, act_fn, rng, n_ticks):
    """The K envs' next n_ticks ticks (and the eval envs', eval_in_stream) -> (stream, replay rows
    [K, n_ticks, ...], mean return of the episodes that ended, NaN if none, env steps)."""
    if in_stream:
      st, es = {k: v for k, v in st.items() if k != "eval"}, st["eval"]
      st, es, traj, finished, steps = stream_eval.collect(env, agent, act_fn, st, es, rng, n_ticks, L,
                                                          cfg.action_repeat, K)
      st = {**st, "eval": es}
    else:
      st, traj, finished, steps = jax.vmap(
          lambda s, k: rollout_lib.stream(env, act_fn, s, k, n_ticks, L, cfg.action_repeat))(st, jax.random.split(rng, K))
    ret = jnp.nansum(finished) / jnp.sum(~jnp.isnan(finished))    # 0 / 0: NaN when none ended
    return st, {k: traj[k] for k in replay.FIELDS}, ret, jnp.sum(steps).astype(jnp.int32)

  def stream_rows(rows):
    """[K, n, ...] rows as replay.insert takes them: [n, ...] for its single ring when K = 1."""
    return {k: v[0] for k, v in rows.items()} if K == 1 else rows

  def random_act(carry, obs, prev_action, first, key):
    del obs, prev_action, first
    return carry, jax.random.uniform(key, (A,), jnp.float32, -1.0, 1.0)

  def init_fn(rng, hparams: dict | None = None) -> RunState:
    hparams = dict(hparams or {})
    level = jnp.asarray(hparams.pop("level", cfg.level), jnp.int32)
    k_agent, k_prefill, k_state = jax.random.split(rng, 3)
    ts = apply_hparams(agent.init(k_agent), hparams)
    if streaming:   # K envs from their first frames, then random actions for the prefill's ticks
      k_start, k_run = jax.random.split(k_prefill)
      st, first_rows = jax.vmap(lambda k: rollout_lib.stream_start(env, k, agent.init_carry(), level))(
          jax.random.split(k_start, K))
      if in_stream:   # the eval envs after the K (their groups free), from a key of their own
        s_eval, es = stream_eval.init(env, agent, ts.params, jax.random.fold_in(k_start, _EVAL_SALT),
                                      level, G, cfg.eval_episodes, L)
        st = {**st, "eval": es,
              "env": jax.tree.map(lambda a, b: jnp.concatenate([a, b.astype(a.dtype)]), st["env"], s_eval)}
      st, rows, _, steps = collect_stream(st, random_act, k_run, P - 1)
      rows = {k: jnp.concatenate([first_rows[k][:, None], rows[k]], 1) for k in replay.FIELDS}
      buf = replay.insert(replay.init(capacity, obs_shape, A, streams=K), stream_rows(rows))
      return RunState(agent=ts, replay=buf, rng=k_state, iteration=jnp.zeros((), jnp.int32),
                      env_steps=steps, level=level, stream=st)
    buf = replay.init(capacity, obs_shape, A)

    def prefill(buf, key):
      rows, ret = collect(random_act, jnp.zeros(()), key, level)
      return replay.insert(buf, rows), ret

    buf, _ = jax.lax.scan(prefill, buf, jax.random.split(k_prefill, cfg.prefill_rounds()))
    return RunState(agent=ts, replay=buf, rng=k_state, iteration=jnp.zeros((), jnp.int32),
                    env_steps=jnp.asarray(cfg.prefill_env_steps(env.episode_length), jnp.int32),
                    level=level)

  def run_updates(state: RunState, k_upd):
    def one_update(ts, key):
      k_sample, k_agent = jax.random.split(key)
      batch = replay.sample(state.replay, k_sample, cfg.batch_size, cfg.seq_len)
      return agent.update(ts, batch, k_agent)

    ts, ms = jax.lax.scan(one_update, state.agent, jax.random.split(k_upd, cfg.updates_per_iter))
    return ts, {k: jnp.mean(v) for k, v in ms.items()}

  def run_collect(state: RunState, ts, k_col):
    """(state with the new frames inserted and env steps counted, mean training return)."""
    def explore_act(carry, obs, prev_action, first, key):
      return agent.act(ts.params, carry, obs, prev_action, first, key, explore=True)
    if streaming:
      st, rows, train_return, steps = collect_stream(state.stream, explore_act, k_col, cfg.collect_steps)
      rows = stream_rows(rows)
    else:
      st, steps = None, steps_per_iter
      rows, train_return = collect(explore_act, agent.init_carry(), k_col, state.level)
    return state.replace(replay=replay.insert(state.replay, rows), stream=st,
                         env_steps=state.env_steps + steps), train_return

  def iteration_fn(state: RunState):
    rng, k_upd, k_col = jax.random.split(state.rng, 3)
    ts, metrics = run_updates(state, k_upd)
    new, metrics["train/return"] = run_collect(state, ts, k_col)
    return new.replace(agent=ts, rng=rng, iteration=state.iteration + 1), metrics

  def eval_fn(state: RunState):
    return evaluate.evaluate(cfg, eval_env, agent, state.agent.params,
                             eval_key(state.rng), state.level, L)

  def updates_fn(state: RunState):
    rng, k_upd = jax.random.split(state.rng)
    ts, metrics = run_updates(state, k_upd)
    return state.replace(agent=ts, rng=rng), metrics

  def collect_fn(state: RunState):
    rng, k_col = jax.random.split(state.rng)
    new, train_return = run_collect(state, state.agent, k_col)
    return new.replace(rng=rng), {"train/return": train_return}

  phases = {"init": init_fn, "iteration": iteration_fn, "eval": eval_fn, "updates": updates_fn,
            "collect": collect_fn}
  if in_stream:
    def eval_start_fn(state: RunState):
      """Starts the first free eval group (the caller checks there is one: stream_eval.start) with
      this state's parameters and eval key."""
      es = state.stream["eval"]
      st, es = stream_eval.start(env, agent, state.stream, es, jnp.argmin(es.status), state.agent.params,
                                 eval_key(state.rng), state.level, state.iteration, state.env_steps, K)
      return state.replace(stream={**st, "eval": es})

    def eval_finish_fn(state: RunState):
      """(state with the earliest-started done group freed, its results: eval_fn's plus the
      snapshot's iteration and env steps); the caller checks one is done (stream_eval.done)."""
      es = state.stream["eval"]
      started = jnp.where(stream_eval.done(es.status, es.t, L), es.iteration, jnp.iinfo(jnp.int32).max)
      es, out = stream_eval.finish(cfg, env, agent, es, jnp.argmin(started), L)
      return state.replace(stream={**state.stream, "eval": es}), out

    def eval_drain_fn(state: RunState):
      st, es = stream_eval.drain(env, agent, state.stream, state.stream["eval"], L, K)
      return state.replace(stream={**st, "eval": es})
    phases.update(eval_start=eval_start_fn, eval_finish=eval_finish_fn, eval_drain=eval_drain_fn)
  return phases


def per_seed_hparams(cfg: config_lib.TrainConfig) -> dict[str, np.ndarray]:
  """config.per_seed as arrays with a leading seed axis (for vmapping init_fn)."""
  out = {}
  for key, values in cfg.per_seed.items():
    out[key] = np.asarray(values, np.int32 if key == "level" else np.float32)
  return out


def seed_keys(cfg: config_lib.TrainConfig) -> jax.Array:
  """uint32 [seeds, 2]: PRNGKey(seed + i) for seed i of the run (so seed i equals a 1-seed run)."""
  return jax.vmap(jax.random.PRNGKey)(jnp.arange(cfg.seeds) + cfg.seed)
