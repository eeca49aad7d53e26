"""A tiny fake env and a tiny fake agent with exactly the docs/INTERFACES.md APIs (fast test layer
for the training program), and a check that they keep to that contract."""
from __future__ import annotations

import copy

import flax.struct
import jax
import jax.numpy as jnp
import optax


@flax.struct.dataclass
class FakeState:
  data: jax.Array          # float32 [2]: position (qpos) and velocity (qvel) of a point mass
  obs: jax.Array           # uint8 [H, W, 3]
  reward: jax.Array
  done: jax.Array
  metrics: dict
  info: dict


class FakeEnv:
  """A point mass on a line drawn as a bright column; reward = closeness to the centre."""

  def __init__(self, image_size=8, episode_length=6, action_size=2, background=None, test=False):
    self.image_size = image_size
    self.test = test          # every episode on the "test split" (see reset)
    self.episode_length = episode_length
    self.action_size = action_size
    self.mj_model = None
    self.camera = 0
    # optional uint8 [S, S, 3] added to every frame: a large static array like PixelEnv's videos,
    # with the same constants() / with_constants() pair
    self.background = background

  def constants(self):
    return {} if self.background is None else {"background": self.background}

  def with_constants(self, constants):
    out = copy.copy(self)
    if self.background is not None:
      out.background = constants["background"]
    return out

  def _obs(self, data, level, split):
    cols = jnp.arange(self.image_size)
    x = (jnp.tanh(data[0]) + 1) / 2 * (self.image_size - 1)
    col = jnp.clip(255 - 60 * jnp.abs(cols - x), 0, 255)
    img = jnp.broadcast_to(col[None, :, None], (self.image_size, self.image_size, 3))
    if self.background is not None:
      img = jnp.maximum(img, self.background.astype(jnp.float32) / 2)
    return jnp.minimum(img * (level / 3.0) + 40.0 * split, 255.0).astype(jnp.uint8)

  def reset(self, rng, level=None, split=None):
    """`split` (0 train, 1 test; may be traced) as a split="train+test" PixelEnv's: a test-split
    episode is drawn brighter (as `FakeEnv(test=True)` draws every one) and auto-resets keep it."""
    data = jax.random.uniform(rng, (2,), minval=-1.0, maxval=1.0)
    level = jnp.asarray(3 if level is None else level, jnp.int32)
    split = jnp.asarray(int(self.test) if split is None else split, jnp.int32)
    info = {"qpos": data[:1], "qvel": data[1:], "first": jnp.asarray(True), "level": level,
            "steps": jnp.zeros((), jnp.int32), "rng": jax.random.fold_in(rng, 1), "split": split}
    return FakeState(data=data, obs=self._obs(data, level, split), reward=jnp.zeros(()),
                     done=jnp.zeros(()), metrics={}, info=info)

  def step(self, state, action):
    """One step; the step after done=1 is an auto-reset (a new episode: reward 0, `first`), as
    PixelEnv's."""
    assert action.shape == (self.action_size,), action.shape
    vel = 0.9 * state.data[1] + 0.2 * action[0]
    pos = state.data[0] + vel
    data = jnp.stack([pos, vel])
    steps = state.info["steps"] + 1
    info = {**state.info, "qpos": data[:1], "qvel": data[1:], "first": jnp.asarray(False), "steps": steps,
            "rng": jax.random.fold_in(state.info["rng"], 2)}
    stepped = state.replace(data=data, obs=self._obs(data, info["level"], info["split"]),
                            reward=jnp.exp(-pos ** 2),
                            done=(steps >= self.episode_length).astype(jnp.float32), info=info)
    fresh = self.reset(state.info["rng"], level=state.info["level"], split=state.info["split"])
    return jax.tree.map(lambda a, b: jnp.where(state.done > 0, a, b), fresh, stepped)

  def render(self, state):
    return {"rgb": state.obs, "segmentation": jnp.zeros(state.obs.shape[:2], jnp.int32)}


@flax.struct.dataclass
class FakeTrainState:
  params: dict
  opt_state: optax.OptState
  lam: jax.Array
  emp_weight: jax.Array
  c0: jax.Array


class FakeAgent:
  """Linear encoder to a D-dim latent, linear reward head, linear policy; one Adam step per update."""

  def __init__(self, obs_shape=(8, 8, 3), action_size=2, latent=4):
    self.obs_shape, self.action_size, self.latent = obs_shape, action_size, latent
    self.opt = optax.adam(1e-2)

  def init(self, rng):
    k1, k2, k3 = jax.random.split(rng, 3)
    n = obs_shape_size = self.obs_shape[0] * self.obs_shape[1] * self.obs_shape[2]
    del obs_shape_size
    params = {"enc": 0.1 * jax.random.normal(k1, (n, self.latent)),
              "rew": 0.1 * jax.random.normal(k2, (self.latent + self.action_size,)),
              "pi": 0.1 * jax.random.normal(k3, (self.latent, self.action_size))}
    return FakeTrainState(params=params, opt_state=self.opt.init(params), lam=jnp.asarray(1.0),
                          emp_weight=jnp.asarray(1.0), c0=jnp.asarray(1000.0))

  def _embed(self, params, obs):
    x = obs.astype(jnp.float32) / 255.0 - 0.5
    return jnp.tanh(x.reshape(*x.shape[:-3], -1) @ params["enc"])

  def update(self, ts, batch, rng):
    B, T = batch["reward"].shape
    assert batch["obs"].shape == (B, T, *self.obs_shape), batch["obs"].shape
    assert batch["action"].shape == (B, T, self.action_size) and batch["first"].dtype == jnp.bool_

    def loss_fn(params):
      z = self._embed(params, batch["obs"])
      pred = jnp.concatenate([z, batch["action"]], -1) @ params["rew"]
      mask = 1.0 - batch["first"].astype(jnp.float32)
      return jnp.mean(mask * (pred - batch["reward"]) ** 2) * ts.emp_weight

    loss, grads = jax.value_and_grad(loss_fn)(ts.params)
    updates, opt_state = self.opt.update(grads, ts.opt_state, ts.params)
    params = optax.apply_updates(ts.params, updates)
    noise = 1e-3 * jax.random.normal(rng, ())
    lam = ts.lam + 1e-4 * (loss - ts.c0 * 1e-4) + noise
    return ts.replace(params=params, opt_state=opt_state, lam=lam), {"loss/model": loss, "dual/lambda": lam}

  def init_carry(self):
    return jnp.zeros((self.latent,))

  def act(self, params, carry, obs, prev_action, first, rng, explore=True):
    z = self._embed(params, obs)
    carry = jnp.where(first, z, 0.5 * carry + 0.5 * z)
    action = jnp.tanh(carry @ params["pi"])
    if explore:
      action = action + 0.3 * jax.random.normal(rng, action.shape)
    return carry, jnp.clip(action, -1, 1)

  def latents(self, params, batch):
    return self._embed(params, batch["obs"])


def test_fakes_keep_the_contract():
  env, agent = FakeEnv(), FakeAgent()
  s = env.reset(jax.random.PRNGKey(0))
  assert s.obs.dtype == jnp.uint8 and s.obs.shape == (8, 8, 3) and bool(s.info["first"])
  s = env.step(s, jnp.ones(2))
  assert s.reward.shape == () and not bool(s.info["first"])
  ts = agent.init(jax.random.PRNGKey(1))
  carry, a = agent.act(ts.params, agent.init_carry(), s.obs, jnp.zeros(2), s.info["first"], jax.random.PRNGKey(2))
  assert a.shape == (2,) and carry.shape == (4,)
