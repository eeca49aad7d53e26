"""Env tests: every task resets, steps and renders under jit + vmap; action repeat; auto-reset;
nested vmap; distractors composited; substeps equal mjx.step; bad input errors.

MJX compiles are slow on CPU, so each task is compiled once (`rollout`, cached, shared with
tests/test_reward_parity.py) at a tiny image size, and the API details are tested on cartpole.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from mjx_infopower import envs
from mjx_infopower.envs import physics

B, T = 16, 4   # envs per task x agent steps: 64 states per task for the reward parity test
SIZE = 16      # image side for the per-task tests (compile time grows with it)
# Tests run tiny batches, so trade run time for compile time (about 40% less on CPU).
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def compiled(fn, *example_args):
  """`jax.jit(fn)` compiled for the shapes of `example_args` with FAST_COMPILE options."""
  return jax.jit(fn).lower(*example_args).compile(compiler_options=FAST_COMPILE)


@dataclasses.dataclass(frozen=True)
class Rollout:
  env: envs.PixelEnv
  first: object   # State [B] after reset
  states: object  # State [T, B] after each step
  actions: np.ndarray  # [T, B, A]


def on_rollouts_worker(task: str):
  """Mark: run on the pytest-xdist worker that compiles `rollout(task)` (and, for cartpole, the
  `cartpole()` programs), so each is compiled once per suite (`make test`: two workers,
  `--dist loadgroup`)."""
  return pytest.mark.xdist_group(f"rollout-{task}")


@functools.lru_cache(maxsize=None)
def rollout(task: str) -> Rollout:
  """Reset B envs and take T random-action steps, action_repeat=1, in one jitted program."""
  env = envs.make(task, image_size=SIZE, action_repeat=1)
  keys = jax.random.split(jax.random.PRNGKey(0), B)
  actions = jax.random.uniform(jax.random.PRNGKey(1), (T, B, env.action_size), minval=-1, maxval=1)

  def run(keys, actions):
    first = jax.vmap(env.reset)(keys)
    def body(s, a):
      s = jax.vmap(env.step)(s, a)
      return s, s
    return first, jax.lax.scan(body, first, actions)[1]

  first, states = jax.device_get(compiled(run, keys, actions)(keys, actions))
  return Rollout(env, first, states, np.asarray(actions))


# Tasks that share their model with a sibling differ only in reward / initial state: their full
# env compile runs with `-m slow`; by default their rewards are checked on the sibling's states.
SIBLINGS = {"walker-stand": "walker-walk", "walker-run": "walker-walk", "hopper-hop": "hopper-stand",
            "cartpole-balance": "cartpole-balance_sparse", "cartpole-swingup": "cartpole-balance_sparse",
            "quadruped-run": "quadruped-walk"}


@pytest.mark.parametrize("task", [pytest.param(t, marks=pytest.mark.slow if t in SIBLINGS else on_rollouts_worker(t))
                                  for t in sorted(envs.TASKS)])
def test_task_resets_steps_renders(task):
  r = rollout(task)
  env, s0, ss = r.env, r.first, r.states
  A = env.action_size
  assert r.actions.shape == (T, B, A)
  assert s0.obs.shape == (B, SIZE, SIZE, 3) and s0.obs.dtype == np.uint8, (s0.obs.shape, s0.obs.dtype)
  assert ss.obs.shape == (T, B, SIZE, SIZE, 3) and ss.obs.dtype == np.uint8
  assert s0.info["first"].all() and not ss.info["first"].any()
  np.testing.assert_array_equal(ss.info["agent_steps"], np.broadcast_to(np.arange(1, T + 1)[:, None], (T, B)))
  assert (s0.reward == 0).all() and (s0.done == 0).all() and (ss.done == 0).all()
  assert ss.reward.dtype == np.float32 and np.isfinite(ss.reward).all()
  assert ss.info["qpos"].shape == (T, B, env.mj_model.nq) and ss.info["qvel"].shape == (T, B, env.mj_model.nv)
  np.testing.assert_array_equal(ss.info["qpos"], ss.data.qpos)
  assert np.isfinite(ss.info["qpos"]).all() and np.isfinite(ss.info["qvel"]).all()
  # Initial states are random (different per env) and the physics moves.
  assert np.ptp(s0.info["qpos"], axis=0).max() > 1e-3, "all envs start in the same state"
  assert np.abs(ss.info["qpos"][-1] - s0.info["qpos"]).max() > 1e-6, "physics did not move"
  # The renderer draws something: frames are not a single colour.
  assert (np.ptp(s0.obs.reshape(B, -1, 3), axis=1) > 0).any(axis=-1).all(), "blank frames"
  assert env.episode_length == 1000 and env.camera == envs.TASKS[task].camera


def test_cameras_and_episode_lengths_are_dreamers():
  for name, spec in envs.TASKS.items():
    assert spec.camera == (2 if name.startswith("quadruped") else 0), name
    assert round(1000 * spec.ctrl_dt / spec.sim_dt) > 0
  env = envs.make("cartpole-balance", image_size=SIZE)  # action_repeat=2 by default
  assert env.episode_length == 500 and env.substeps_per_agent_step == 2


def test_unknown_task_lists_known_ones():
  with pytest.raises(ValueError, match="unknown task 'walker-jump'.*walker-walk"):
    envs.make("walker-jump")


@pytest.mark.parametrize("overrides, message", [
    ({"image_sise": 64}, "unknown env overrides"),
    ({"distractor": "kinetics"}, "distractor must be one of"),
    ({"level": 4}, "level must be"),
    ({"action_repeat": 3}, "does not divide"),
    ({"image_size": 0}, "image_size"),
])
def test_bad_overrides_are_named(overrides, message):
  with pytest.raises(ValueError, match=message):
    envs.make("cartpole-balance", **overrides)


# ---- API details on cartpole, nested vmap [seeds=2, envs=2], action_repeat 2 --------------------

def _keys(seed):
  return jax.random.split(jax.random.PRNGKey(seed), 4).reshape(2, 2, -1)


@functools.lru_cache(maxsize=None)
def cartpole():
  """cartpole env (action_repeat 2) with reset / step / render compiled for [2, 2] nested vmap."""
  env = envs.make("cartpole-balance_sparse", image_size=SIZE, action_repeat=2)
  nest = lambda f: jax.vmap(jax.vmap(f))
  reset = compiled(nest(env.reset), _keys(0))
  s = jax.eval_shape(nest(env.reset), _keys(0))
  step = compiled(nest(env.step), s, jnp.zeros((2, 2, 1)))
  render = compiled(nest(env.render), s)
  return env, reset, step, render


@on_rollouts_worker("cartpole-balance_sparse")
def test_nested_vmap_and_action_repeat_matches_two_control_steps():
  env, reset, step, _ = cartpole()
  s0 = reset(_keys(3))
  assert s0.obs.shape == (2, 2, SIZE, SIZE, 3)
  a = jnp.full((2, 2, 1), 0.7)
  s1 = step(s0, a)
  assert s1.obs.shape == (2, 2, SIZE, SIZE, 3) and s1.reward.shape == (2, 2)
  # Same physics as two action_repeat=1 steps: same state, reward = the sum of both.
  one = rollout("cartpole-balance_sparse").env
  step1 = compiled(jax.vmap(jax.vmap(one.physics_step)), s0, a)
  half = step1(s0, a)
  t = step1(half, a)
  np.testing.assert_allclose(s1.info["qpos"], t.info["qpos"], atol=1e-6)
  np.testing.assert_allclose(s1.reward, t.reward + half.reward, atol=1e-6)
  assert (t.info["agent_steps"] == 2).all() and (s1.info["agent_steps"] == 1).all()


def test_action_repeat_renders_once_per_agent_step():
  env = envs.make("cartpole-balance_sparse", image_size=SIZE, action_repeat=4)
  calls = []
  real = env.renderer.render
  env._renderer = dataclasses.replace(env.renderer, render=lambda d: calls.append(1) or real(d))  # pylint: disable=protected-access
  s = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
  assert len(calls) == 1
  jax.eval_shape(env.step, s, jnp.zeros(1))
  assert len(calls) == 2, f"step rendered {len(calls) - 1} times"


@on_rollouts_worker("cartpole-balance_sparse")
def test_obs_is_the_state_the_agent_is_in():
  env, reset, step, render = cartpole()
  s = step(reset(_keys(4)), jnp.ones((2, 2, 1)))
  frames = render(s)
  np.testing.assert_array_equal(s.obs, frames["rgb"])
  assert frames["segmentation"].dtype == np.int32 and frames["segmentation"].shape == (2, 2, SIZE, SIZE)


@on_rollouts_worker("cartpole-balance_sparse")
def test_auto_reset_starts_a_new_episode():
  env, reset, step, render = cartpole()
  s0 = reset(_keys(5))
  a = jnp.ones((2, 2, 1))
  # Time limit: the step that reaches episode_length returns done=1 ...
  s = s0.replace(info=dict(s0.info, agent_steps=jnp.full((2, 2), env.episode_length - 1, jnp.int32)))
  last = step(s, a)
  assert (last.done == 1).all() and not last.info["first"].any()
  # ... and the next step starts a new episode: first frame, zero reward, step counter 0.
  new = step(last, a)
  assert new.info["first"].all() and (new.done == 0).all() and (new.reward == 0).all()
  assert (new.info["agent_steps"] == 0).all()
  cont = step(last.replace(done=jnp.zeros((2, 2))), a)
  assert np.abs(new.info["qpos"] - cont.info["qpos"]).max() > 1e-3, "auto-reset kept the old state"
  # The new initial state is in cartpole's initial distribution (|cart| <= .1, |angle| <= .034).
  assert (np.abs(new.info["qpos"][..., 0]) <= 0.1).all() and (np.abs(new.info["qpos"][..., 1]) <= 0.034).all()
  assert (np.abs(new.data.time) < 1e-9).all()
  np.testing.assert_array_equal(new.obs, render(new)["rgb"])
  # After the new first frame, steps continue as usual.
  nxt = step(new, a)
  assert not nxt.info["first"].any() and (nxt.info["agent_steps"] == 1).all()


def test_brax_training_wrappers_run_on_the_env():
  """brax's own `training.wrap` (Vmap + Episode + AutoReset wrappers) runs on the env: brax's
  AutoResetWrapper reads and replaces `pipeline_state` (our `data`), and its EpisodeWrapper's
  `info["steps"]` is its own (ours: `agent_steps`); with `time_limit=False` brax ends the
  episode and marks it truncated, as its agents expect."""
  from brax.envs.wrappers import training
  env = envs.make("cartpole-balance", image_size=16, time_limit=False)
  wrapped = training.wrap(env, episode_length=3, action_repeat=1)
  keys = jax.random.split(jax.random.PRNGKey(0), 2)
  state = compiled(wrapped.reset, keys)(keys)
  step = compiled(wrapped.step, state, jnp.zeros((2, env.action_size)))
  assert state.pipeline_state is state.data and state.replace(pipeline_state=None).data is None
  first_qpos = np.asarray(state.pipeline_state.qpos)
  seen = []
  for _ in range(4):
    state = step(state, jnp.zeros((2, env.action_size)))
    seen.append((state.done.tolist(), state.info["truncation"].tolist(), state.info["steps"].tolist()))
  assert seen == [([0, 0], [0, 0], [1, 1]), ([0, 0], [0, 0], [2, 2]), ([1, 1], [1, 1], [3, 3]),
                  ([0, 0], [0, 0], [1, 1])], seen
  assert state.obs.dtype == jnp.uint8 and state.obs.shape == (2, 16, 16, 3)
  assert (np.asarray(state.reward) > 0).all() and not np.allclose(state.pipeline_state.qpos, first_qpos)


@on_rollouts_worker("walker-walk")
def test_substeps_equal_mjx_step():
  """step1(step2(.)) repeated == mjx.step repeated (then step1), on walker (contacts, Euler)."""
  task = envs.TASKS["walker-walk"]
  env = rollout("walker-walk").env
  m = env.mjx_model
  d0 = jax.tree.map(lambda x: x[0, 0], rollout("walker-walk").states.data)
  d0 = d0.replace(ctrl=jnp.full(env.action_size, 0.5))

  def both(d):
    ours = physics.substeps(m, d, 10)
    ref = jax.lax.scan(lambda d, _: (mjx.step(m, d), None), d, None, length=10)[0]
    return ours, physics.step1(m, ref)

  ours, ref = compiled(both, d0)(d0)
  del task
  np.testing.assert_allclose(ours.qpos, ref.qpos, atol=1e-5)
  np.testing.assert_allclose(ours.xpos, ref.xpos, atol=1e-5)
  np.testing.assert_allclose(ours.sensordata, ref.sensordata, atol=1e-4)


def test_distractor_is_composited_where_background():
  env = envs.make("cartpole-balance_sparse", image_size=SIZE, action_repeat=2, distractor="procedural",
                  distractor_options={"num_videos": 4, "frames": 8})
  keys = jax.random.split(jax.random.PRNGKey(6), 3)

  def run(keys):
    s0 = jax.vmap(env.reset)(keys)
    s1 = jax.vmap(env.step)(s0, jnp.zeros((3, 1)))
    return s0, s1, jax.vmap(env.render)(s1)

  s0, s1, clean = compiled(run, keys)(keys)
  agent = clean["segmentation"] >= 0
  background = clean["segmentation"] == -1
  assert background.any() and agent.any()
  obs, rgb = np.asarray(s1.obs), np.asarray(clean["rgb"])
  floor = np.isin(np.asarray(clean["segmentation"]), env.renderer.floor_geom_ids)
  body = agent & ~floor
  np.testing.assert_array_equal(obs[body], rgb[body])
  assert (obs[background] != rgb[background]).any(), "no video behind the agent"
  assert (s1.info["distractor"].steps == s0.info["distractor"].steps + 1).all()
  # the videos as an input of the program (train/loop.py's form) give the same frames
  consts = env.constants()
  assert set(consts) == {"videos"} and consts["videos"].shape[1] == 8   # the train split's videos
  bound = jax.jit(lambda c, k: jax.vmap(env.with_constants(c).reset)(k).obs)(consts, keys)
  np.testing.assert_array_equal(bound, s0.obs)
  assert env.with_constants(consts).distractor is not env.distractor and env.distractor.videos is consts["videos"]
  with pytest.raises(ValueError, match="do not match"):
    env.with_constants({})
  clean_env = envs.make("cartpole-balance_sparse", image_size=SIZE)
  assert clean_env.constants() == {} and clean_env.with_constants({}).distractor is None


def test_train_and_test_videos_in_one_env_keep_each_env_in_its_split():
  """split="train+test": `reset(rng, split=...)` picks each env's videos; its auto-reset keeps
  them (one vmapped step can run training and evaluation episodes side by side). Playback's
  switches keep them too: tests/test_distractors.py."""
  env = envs.make("cartpole-balance_sparse", image_size=SIZE, distractor="procedural", split="train+test",
                  distractor_options={"num_videos": 10, "frames": 4})
  n_train = env.distractor.num_train
  keys = jax.random.split(jax.random.PRNGKey(2), 8)
  split = jnp.arange(8) % 2

  def run(keys, split):
    s0 = jax.vmap(env.reset)(keys, None, split)
    return s0, jax.vmap(env.physics_step)(s0.replace(done=jnp.ones(8)), jnp.zeros((8, 1)))   # auto-reset

  states = compiled(run, keys, split)(keys, split)
  assert np.asarray(states[1].info["first"]).all()
  for s in states:
    np.testing.assert_array_equal(np.asarray(s.info["distractor"].video) >= n_train, np.asarray(split) == 1)
  assert n_train == 8


@on_rollouts_worker("quadruped-walk")
def test_quadruped_initial_height_is_dm_controls():
  """Our analytic non-contacting height == dm_control's 1 cm search, same orientations."""
  from dm_control import suite  # pylint: disable=g-import-not-at-top
  from dm_control.suite import quadruped as dmc_quadruped  # pylint: disable=g-import-not-at-top
  physics = suite.load("quadruped", "walk", task_kwargs={"random": 0}).physics
  inits = rollout("quadruped-walk").first.info["qpos"]  # reset states of B envs
  for qpos in np.asarray(inits)[:6]:
    dmc_quadruped._find_non_contacting_height(physics, qpos[3:7])  # pylint: disable=protected-access
    assert abs(physics.data.qpos[2] - qpos[2]) < 1e-5, (physics.data.qpos[2], qpos[2])
    assert physics.data.ncon == 0


@pytest.mark.parametrize("task", [pytest.param(t, marks=on_rollouts_worker(t))
                                  for t in ["ball_in_cup-catch", "finger-spin"]])
def test_initial_states_do_not_penetrate(task):
  """dm_control rejects penetrating initial states; so do we (checked with MuJoCo's collision)."""
  from dm_control import suite  # pylint: disable=g-import-not-at-top
  domain, name = task.split("-")
  physics = suite.load(domain, name, task_kwargs={"random": 0}).physics
  for qpos in np.asarray(rollout(task).first.info["qpos"]):
    with physics.reset_context():
      physics.data.qpos[:] = qpos
    assert physics.data.ncon == 0, (task, qpos)


@on_rollouts_worker("ball_in_cup-catch")
def test_auto_reset_spare_is_refilled_with_accepted_states():
  """ball_in_cup keeps a spare initial state for auto-reset: used on a new episode, then refilled
  one candidate per step with non-penetrating states only."""
  from dm_control import suite  # pylint: disable=g-import-not-at-top
  r = rollout("ball_in_cup-catch")
  env = r.env
  info = jax.tree.map(lambda x: x[0], r.first.info)
  assert bool(info["spare_ok"])
  nxt = compiled(env._next_initial_state, info, jax.random.PRNGKey(0), jnp.ones((), bool))  # pylint: disable=protected-access
  used, upd = nxt(info, jax.random.PRNGKey(0), jnp.ones((), bool))
  np.testing.assert_array_equal(used.qpos, info["spare_init"].qpos)  # a new episode uses the spare
  physics = suite.load("ball_in_cup", "catch", task_kwargs={"random": 0}).physics
  info = dict(info, **upd)
  filled = 0
  for i in range(40):
    before = np.asarray(info["spare_init"].qpos)
    _, upd = nxt(info, jax.random.PRNGKey(i + 1), jnp.zeros((), bool))
    if bool(info["spare_ok"]):  # a valid spare is kept until used
      np.testing.assert_array_equal(upd["spare_init"].qpos, before)
    info = dict(info, **upd)
    if bool(info["spare_ok"]):
      filled += 1
      with physics.reset_context():
        physics.data.qpos[:] = np.asarray(info["spare_init"].qpos)
      assert physics.data.ncon == 0
  assert filled > 30


def test_shadows_off_changes_only_shading():
  """`shadows=False` (the faster renderer) sees the same geometry and never draws darker."""
  key = jax.random.PRNGKey(11)
  out = {}
  for shadows in (True, False):
    env = envs.make("walker-walk", image_size=SIZE, shadows=shadows)
    out[shadows] = compiled(lambda k, env=env: env.render(env.reset(k)), key)(key)
  np.testing.assert_array_equal(out[True]["segmentation"], out[False]["segmentation"])
  lit, shadowed = np.asarray(out[False]["rgb"], int), np.asarray(out[True]["rgb"], int)
  assert (shadowed <= lit + 1).all(), "a shadow made a pixel brighter"


def test_render_cli_writes_video_and_grid_and_refuses_bad_input(tmp_path, capsys):
  """`mjx-infopower render`: the mp4 has steps + 1 frames of all envs side by side (1-pixel gaps,
  padded to even sides: mp4v drops an odd last column), the PNG one row per env; an existing
  output (without --overwrite) and an empty video folder are one-line errors that write nothing."""
  import cv2
  from mjx_infopower import cli
  from tests import test_logs_plots
  out = tmp_path / "p.mp4"
  base = ["render", "--task", "cartpole-balance", "--image-size", "16", "--num-envs", "2",
          "--steps", "3", "--scale", "2", "--grid-columns", "2", "--out", str(out)]
  assert cli.main(base) == 0
  frames = test_logs_plots.read_video(out)
  assert len(frames) == 4 and frames[0].shape[:2] == (32, 2 * 32 + 2), (len(frames), frames[0].shape)
  grid = cv2.imread(str(tmp_path / "p.png"))
  assert grid.shape[:2] == (2 * 32 + 1, 2 * 32 + 1) and np.ptp(grid) > 0   # 1-px white gaps
  mtime = out.stat().st_mtime_ns
  assert cli.main(base) == 2 and "already exists; pass --overwrite" in capsys.readouterr().err
  assert out.stat().st_mtime_ns == mtime
  (tmp_path / "empty").mkdir()
  assert cli.main(base[:-1] + [str(tmp_path / "q.mp4"), "--distractor", "natural", "--video-dir",
                               str(tmp_path / "empty")]) == 2
  assert "no videos or image-sequence folders" in capsys.readouterr().err
  assert not (tmp_path / "q.mp4").exists()
