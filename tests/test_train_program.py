"""The training program on the fake env/agent: init + iteration + eval jit and vmap over seeds, a
vmapped 2-seed run equals two separate 1-seed runs, per-seed hyperparameters reach the state."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_infopower.train import config
from mjx_infopower.train import program
from mjx_infopower.train import stream_eval
from tests.test_train_fakes import FakeAgent, FakeEnv


def _cfg(**kw):
  base = dict(image_size=8, env_steps=60, episode_steps=0, prefill_episodes=2, updates_per_iter=3,
              batch_size=2, seq_len=4, eval_every=12, sim_points=5, seeds=2)
  base.update(kw)
  return config.load("debug", **base)


def _program(cfg):
  env, agent = FakeEnv(), FakeAgent()
  return program.make_train(cfg, env, FakeEnv(), agent)


def test_vmapped_seeds_equal_separate_runs():
  cfg = _cfg(per_seed={"c0": [1000.0, 10.0], "level": [3, 1]})
  init_fn, iteration_fn, eval_fn = _program(cfg)
  keys = program.seed_keys(cfg)
  hp = program.per_seed_hparams(cfg)
  init_v = jax.jit(jax.vmap(init_fn))
  iter_v = jax.jit(jax.vmap(iteration_fn))
  eval_v = jax.jit(jax.vmap(eval_fn))
  state = init_v(keys, hp)
  assert state.replay.obs.shape[0] == 2 and state.replay.obs.dtype == jnp.uint8
  np.testing.assert_array_equal(state.level, [3, 1])
  np.testing.assert_allclose(state.agent.c0, [1000.0, 10.0])
  # prefill: 2 episodes of 7 frames each per seed, first flags on the episode starts
  assert int(state.replay.written[0]) == 14 and int(state.env_steps[0]) == 2 * 6 * 2
  np.testing.assert_array_equal(np.asarray(state.replay.first[0, :14]), np.arange(14) % 7 == 0)
  for _ in range(2):
    state, m = iter_v(state)
  assert set(m) >= {"loss/model", "dual/lambda", "train/return"} and m["train/return"].shape == (2,)
  ev = eval_v(state)
  assert ev["frames"].shape == (2, 7, 8, 8, 3) and ev["frames"].dtype == jnp.uint8
  assert np.all((np.asarray(ev["sim"]) >= 0) & (np.asarray(ev["sim"]) <= 1)), ev["sim"]

  # the same two seeds run one at a time, unbatched and unjitted-by-vmap
  for i in range(2):
    one = init_fn(keys[i], jax.tree.map(lambda x: x[i], hp))
    it1 = jax.jit(iteration_fn)
    for _ in range(2):
      one, m1 = it1(one)
    ev1 = jax.jit(eval_fn)(one)
    mine = jax.tree.map(lambda x: np.asarray(x[i]), state)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6), mine,
                 jax.tree.map(np.asarray, one))
    for k in m:
      np.testing.assert_allclose(m1[k], m[k][i], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ev1["eval/return"], ev["eval/return"][i], rtol=1e-5)
    np.testing.assert_array_equal(ev1["frames"], ev["frames"][i])
  # seeds differ from each other
  assert not np.allclose(state.agent.params["enc"][0], state.agent.params["enc"][1])


def test_bad_sizes_are_refused_with_the_field_name():
  with pytest.raises(ValueError, match="seq_len 40"):
    _program(_cfg(seq_len=40))
  with pytest.raises(ValueError, match="replay capacity 3"):
    _program(_cfg(replay_capacity=3))
  with pytest.raises(ValueError, match="per_seed\\['c0'\\] has 1 values for 2 seeds"):
    _cfg(per_seed={"c0": [1.0]})
  with pytest.raises(ValueError, match="not a traced leaf"):
    init_fn, _, _ = _program(_cfg(seeds=1, per_seed={"empowerment_weight": [2.0]}))
    program.apply_hparams(FakeAgent().init(jax.random.PRNGKey(0)), {"nonexistent": 1.0})


def test_k_envs_per_seed_fill_the_replay_in_episode_order():
  cfg = _cfg(seeds=1, envs_per_seed=2, prefill_episodes=3)      # 2 prefill rounds of 2 episodes
  init_fn, iteration_fn, _ = _program(cfg)
  state = jax.jit(init_fn)(jax.random.PRNGKey(0))
  assert int(state.replay.written) == 2 * 2 * 7 and int(state.env_steps) == 2 * 2 * 6 * 2
  state, m = jax.jit(iteration_fn)(state)
  assert int(state.replay.written) == 6 * 7 and int(state.env_steps) == 3 * 2 * 6 * 2
  np.testing.assert_array_equal(np.asarray(state.replay.first[:42]), np.arange(42) % 7 == 0)
  # the two parallel episodes of an iteration differ (own reset keys and noise)
  obs = np.asarray(state.replay.obs[28:42]).reshape(2, 7, -1)
  assert not np.array_equal(obs[0], obs[1])


def test_constants_as_inputs_equal_closed_over_constants():
  """loop.py's form (program.make_train_with_constants + sharding.jit_seeds_with_constants: the
  envs' large static arrays passed to the executable) computes what make_train's closures do, and
  the array is an input of the lowered program, not a constant in it."""
  from mjx_infopower.train import sharding
  cfg = _cfg()
  bg = np.random.default_rng(0).integers(0, 255, (8, 8, 3), dtype=np.uint8)
  envs = FakeEnv(background=bg), FakeEnv(background=255 - bg)
  keys, hp = program.seed_keys(cfg), program.per_seed_hparams(cfg)
  init_fn, iteration_fn, eval_fn = program.make_train(cfg, *envs, FakeAgent())
  ref = jax.jit(jax.vmap(init_fn))(keys, hp)
  ref_it, ref_m = jax.jit(jax.vmap(iteration_fn))(ref)
  ref_ev = jax.jit(jax.vmap(eval_fn))(ref_it)

  consts, init_c, iteration_c, eval_c = program.make_train_with_constants(cfg, *envs, FakeAgent())
  assert set(consts) == {"train", "eval"} and set(consts["train"]) == {"background"}
  mesh = sharding.make_mesh(cfg.seeds)
  init_v = sharding.jit_seeds_with_constants(init_c, consts, mesh)
  iter_v = sharding.jit_seeds_with_constants(iteration_c, consts, mesh, donate=True)
  eval_v = sharding.jit_seeds_with_constants(eval_c, consts, mesh)
  shapes = jax.eval_shape(init_v, keys, hp)
  state = init_v(keys, hp)
  assert jax.tree.map(lambda s: s.shape, shapes) == jax.tree.map(lambda x: x.shape, state)
  np.testing.assert_array_equal(state.replay.obs, ref.replay.obs)   # the background is drawn
  state, m = iter_v.lower(state).compile()(state)                   # the loop's compile-ahead path
  ev = eval_v(state)
  jax.tree.map(np.testing.assert_array_equal, (state, m, ev), (ref_it, ref_m, ref_ev))

  # a 64 KB random array: in the lowered text of the closure form, not of the input form
  big = np.random.default_rng(1).integers(0, 255, (128, 128, 4), dtype=np.uint8)
  f = lambda c, x: c["b"][x % 128].astype(jnp.int32).sum()
  closed = jax.jit(lambda x: f({"b": jnp.asarray(big)}, x)).lower(1).as_text()
  as_input = sharding.jit_seeds_with_constants(f, {"b": big}, mesh)
  text = as_input.lower(jnp.ones(cfg.seeds, jnp.int32)).as_text()
  assert len(closed) > big.nbytes and len(text) < big.nbytes / 10, (len(closed), len(text))

  # Collection draws the train env's videos and evaluation the test env's: with a train background
  # of 200 every replay pixel is >= 100 (FakeEnv: max(image, background / 2)); the eval frames,
  # over a background of 2, are not.
  envs = FakeEnv(background=np.full((8, 8, 3), 200, np.uint8)), FakeEnv(background=np.full((8, 8, 3), 2, np.uint8))
  consts, init_c, _, eval_c = program.make_train_with_constants(cfg, *envs, FakeAgent())
  state = sharding.jit_seeds_with_constants(init_c, consts, mesh)(keys, hp)
  frames = np.asarray(sharding.jit_seeds_with_constants(eval_c, consts, mesh)(state)["frames"])
  written = int(np.asarray(state.replay.written)[0])
  assert np.asarray(state.replay.obs)[:, :written].min() >= 100 and frames.min() < 100


def test_a_wrapped_env_keeps_its_arrays_closed_over():
  """An env whose class lacks constants / with_constants but forwards attributes to an inner env
  that has them (brax's Wrapper) is not unwrapped by the hoisting: nothing is hoisted."""
  class Forwarding:
    def __init__(self, env):
      self.env = env

    def __getattr__(self, name):
      return getattr(self.env, name)

  inner = FakeEnv(background=np.zeros((8, 8, 3), np.uint8))
  wrapped = Forwarding(inner)
  assert program.env_constants(inner) == {"background": inner.background}
  assert program.env_constants(wrapped) == {} and program.with_env_constants(wrapped, {}) is wrapped


def test_replicate_places_once_and_keeps_placed_arrays():
  """loop.py replicates the videos once and hands the same arrays to its three programs: an array
  already replicated is not placed again (on a GPU each placement is a new device buffer)."""
  from jax.sharding import NamedSharding, PartitionSpec
  from mjx_infopower.train import sharding
  mesh = sharding.make_mesh(2)
  host = {"v": np.arange(12, dtype=np.uint8).reshape(3, 4)}
  placed = sharding.replicate(host, mesh)
  assert isinstance(placed["v"], jax.Array)
  assert placed["v"].sharding.is_equivalent_to(NamedSharding(mesh, PartitionSpec()), 2)
  np.testing.assert_array_equal(placed["v"], host["v"])
  assert sharding.replicate(placed, mesh)["v"] is placed["v"]
  bound = sharding.jit_seeds_with_constants(lambda c, x: x + c["v"].sum(), placed, mesh)
  assert bound._constants["v"] is placed["v"]
  np.testing.assert_array_equal(bound(jnp.zeros(2, jnp.int32)), [66, 66])


def test_streaming_envs_run_on_across_iterations():
  # 2 envs per seed, 4 ticks each per iteration; the fake env's episode is 6 steps = 7 ticks
  cfg = _cfg(envs_per_seed=2, collect_steps=4, prefill_episodes=2, env_steps=60)
  P = cfg.prefill_ticks(6)
  assert P == 7 and cfg.prefill_env_steps(6) == 2 * 2 * 6
  n = cfg.num_iterations(6)
  assert cfg.stream_env_steps(P + n * 4, 6) >= 60 > cfg.stream_env_steps(P + (n - 1) * 4, 6)
  assert cfg.capacity(6) == 2 * (P + n * 4)
  init_fn, iteration_fn, _ = _program(cfg)
  iter_v = jax.jit(jax.vmap(iteration_fn))
  state = jax.jit(jax.vmap(init_fn))(program.seed_keys(cfg), program.per_seed_hparams(cfg))
  assert int(state.replay.written[0]) == 7 and int(state.env_steps[0]) == 24
  returns = []
  for _ in range(3):
    state, m = iter_v(state)
    returns.append(np.asarray(m["train/return"]))
  assert int(state.replay.written[0]) == 19
  np.testing.assert_array_equal(state.env_steps, cfg.stream_env_steps(19, 6))   # 2*2*(19 - 3)
  cap = state.replay.obs.shape[1] // 2           # per seed: 2 rings, one per env
  rows = {k: np.asarray(getattr(state.replay, k))[0].reshape(2, cap, *getattr(state.replay, k).shape[2:])[:, :19]
          for k in ("first", "reward", "action")}
  np.testing.assert_array_equal(rows["first"], np.broadcast_to(np.arange(19) % 7 == 0, (2, 19)))
  assert (rows["reward"][rows["first"]] == 0).all() and (rows["action"][rows["first"]] == 0).all()
  # iteration 2 (ticks 11-14) ends the episode of rows 7-13 in both envs; iteration 3 ends none
  np.testing.assert_allclose(returns[1][0], rows["reward"][:, 8:14].sum(1).mean(), rtol=1e-5)
  assert np.isnan(returns[2]).all() and np.isfinite(returns[0]).all()
  # the vmapped run's seed 1 equals a run of that seed alone
  one = jax.jit(init_fn)(program.seed_keys(cfg)[1])
  for _ in range(3):
    one, _ = jax.jit(iteration_fn)(one)
  jax.tree.map(lambda a, b: np.testing.assert_allclose(np.asarray(a)[1], b, rtol=1e-5, atol=1e-6),
               state, jax.tree.map(np.asarray, one))
  with pytest.raises(ValueError, match="multiple of envs_per_seed 2"):
    _cfg(envs_per_seed=2, collect_steps=4, replay_capacity=33)
  # 2 prefill episodes of 7 frames over 5 envs: 3 ticks each < seq_len 4; 3 episodes give 5 ticks,
  # 4 envs 4 (and the program builds)
  with pytest.raises(ValueError, match=r"seq_len 4 is longer than the 3 frames .*2 prefill episodes of 7 "
                                       r"frames over 5 envs\): use prefill_episodes >= 3 or envs_per_seed <= 4"):
    _program(_cfg(seeds=1, envs_per_seed=5, collect_steps=4))
  _program(_cfg(seeds=1, envs_per_seed=5, collect_steps=4, prefill_episodes=3))
  _program(_cfg(seeds=1, envs_per_seed=4, collect_steps=4))
  # one env streaming: the replay's single ring, 7 prefill ticks then 4 a time
  cfg1 = _cfg(seeds=1, collect_steps=4)
  init1, iter1, _ = _program(cfg1)
  s1, _ = jax.jit(iter1)(jax.jit(init1)(jax.random.PRNGKey(0)))
  assert s1.replay.streams == 1 and int(s1.replay.written) == 2 * 7 + 4
  np.testing.assert_array_equal(np.asarray(s1.replay.first[:18]), np.arange(18) % 7 == 0)


# `make test-slow` (49 s in CI's suite): the fakes above check the stream's logic; this, the
# rows of a real MJX env and a checkpoint of its data.
@pytest.mark.slow
def test_a_pixel_env_streams_the_rows_of_a_rollout_then_auto_resets(tmp_path):
  """MJX cartpole streamed tick by tick writes a rollout's rows, then the auto-reset's first
  frame; and a checkpoint of the stream round-trips: its MJX data has zero-size arrays (cartpole's
  `act`), which orbax cannot save, so they are left out and rebuilt from the abstract state."""
  from mjx_infopower import envs
  from mjx_infopower.train import checkpoint, rollout
  env = envs.make("cartpole-balance", image_size=16)
  L, A = 4, env.action_size

  def act(carry, obs, prev_action, first, key):   # deterministic, from the frame
    return carry, jnp.full((A,), jnp.tanh(obs.astype(jnp.float32).mean() / 64.0 - 1.0))

  rng = jax.random.PRNGKey(3)
  want = jax.jit(lambda k: rollout.rollout(env, act, jnp.zeros(()), k, L, 3))(rng)
  st, row0 = jax.jit(lambda k: rollout.stream_start(env, k, jnp.zeros(()), 3))(jax.random.split(rng)[0])
  st, rows, finished, steps = jax.jit(
      lambda s: rollout.stream(env, act, s, jax.random.PRNGKey(9), L + 2, L, 2))(st)
  got = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), row0, rows)   # L + 3 rows
  for k in ("obs", "action", "reward", "first", "qpos"):
    np.testing.assert_allclose(np.asarray(got[k][:L + 1], np.float32), np.asarray(want[k], np.float32),
                               rtol=1e-5, atol=1e-5, err_msg=k)
  # tick L + 1 is the env's auto-reset: the next episode's first frame, then its first step
  np.testing.assert_array_equal(np.asarray(got["first"][L:]), [False, True, False])
  assert float(got["reward"][L + 1]) == 0 and not np.asarray(got["action"][L + 1]).any()
  assert not np.array_equal(np.asarray(got["obs"][L + 1]), np.asarray(got["obs"][L]))
  assert int(steps) == (L + 1) * 2 and int(st["t"]) == 1
  np.testing.assert_allclose(float(finished[L]), float(want["reward"].sum()), rtol=1e-5)
  assert np.isnan(np.asarray(finished)[np.arange(L + 2) != L]).all()
  assert any(x.size == 0 for x in jax.tree.leaves(st))
  path = checkpoint.save(str(tmp_path), st, 1, 0, config.load("debug"), 1)
  back = checkpoint.restore(path, jax.eval_shape(lambda: st))
  assert jax.tree.structure(back) == jax.tree.structure(st)
  for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(st)):
    assert a.shape == b.shape and a.dtype == b.dtype, (a.shape, b.shape, a.dtype, b.dtype)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


# `make test-slow` (31 s in CI's suite): tests/test_train_run.py's in-stream test checks the same
# through the host loop's records (evaluations equal, training records equal, resume); this one
# compares the whole states and the group bookkeeping phase by phase.
@pytest.mark.slow
def test_evaluation_in_the_stream_equals_evaluate_and_leaves_training_unchanged():
  """eval_in_stream: a group started at a state runs `eval_fn`'s episodes at that state (same
  returns, frames, sim) inside the collection's env step, and the training state (replay, agent,
  the K envs) is the same as without it."""
  kw = dict(envs_per_seed=2, collect_steps=4, env_steps=100, eval_episodes=3)
  cfg, plain_cfg = _cfg(eval_in_stream=True, **kw), _cfg(**kw)
  assert cfg.eval_period(6) == 1 and cfg.eval_groups(6) == 2     # 6 ticks an episode, 4 a call
  phases = program.make_phases(cfg, FakeEnv(), FakeEnv(test=True), FakeAgent())
  plain = program.make_phases(plain_cfg, FakeEnv(), FakeEnv(test=True), FakeAgent())
  v = {k: jax.jit(jax.vmap(f)) for k, f in phases.items()}
  keys = program.seed_keys(cfg)
  state, ref = v["init"](keys), jax.jit(jax.vmap(plain["init"]))(keys)
  assert jax.tree.leaves(state.stream["env"])[0].shape[:2] == (2, 2 + 2 * 3)
  want, ended = [], []
  for it in range(4):
    if it in (0, 1, 3):                                  # groups 0, 1, then 0 again (freed at 2)
      want.append(jax.jit(jax.vmap(plain["eval"]))(state))
      state = v["eval_start"](state)
      assert np.asarray(state.stream["eval"].iteration)[0].tolist() == {0: [0, 0], 1: [0, 1], 3: [3, 1]}[it]
    state, m = v["iteration"](state)
    ref, m_ref = jax.jit(jax.vmap(plain["iteration"]))(ref)
    for k in m:
      np.testing.assert_allclose(m[k], m_ref[k], rtol=1e-5, atol=1e-6, err_msg=k)
    status, t = np.asarray(state.stream["eval"].status), np.asarray(state.stream["eval"].t)
    for _ in range(stream_eval.done(status, t, 6)[0].sum()):
      state, out = v["eval_finish"](state)
      ended.append((it, out))
  assert [it for it, _ in ended] == [1, 2]        # started before iterations 0 and 1, 8 ticks each
  state = v["eval_drain"](state)                  # the one started before iteration 3 has 4 ticks
  assert stream_eval.done(np.asarray(state.stream["eval"].status), np.asarray(state.stream["eval"].t), 6)[0].tolist() == [True, False]
  state, out = v["eval_finish"](state)
  ended.append((4, out))
  assert not np.asarray(state.stream["eval"].status).any()
  for (_, got), exp, it in zip(ended, want, (0, 1, 3)):
    np.testing.assert_allclose(got["eval/return"], exp["eval/return"], rtol=1e-6)
    np.testing.assert_allclose(got["sim"], exp["sim"], rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(got["frames"], exp["frames"])
    np.testing.assert_array_equal(got["eval/iteration"], [it, it])
  assert np.asarray(want[0]["frames"]).min() >= 40      # the test split's (brighter) frames
  # training: the run without the eval envs (to float rounding: XLA vectorises the wider batch of
  # the one env step differently, e.g. the fake's exp)
  mine = state.replace(stream={k: jax.tree.map(lambda x: x[:, :2], v) if k == "env" else v
                               for k, v in state.stream.items() if k != "eval"})
  jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7),
               jax.tree.map(np.asarray, mine), jax.tree.map(np.asarray, ref))
  with pytest.raises(ValueError, match="eval_in_stream needs collect_steps"):
    _cfg(eval_in_stream=True)
