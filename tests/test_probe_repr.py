"""scripts/probe_repr.py --policy: a run's exported parameters, probed on fresh frames, give each
seed's readout of exactly those parameters; a run of another task is refused."""
import jax
import numpy as np
import pytest

from mjx_infopower.train import config, export, program
from tests import script_module

probe_repr = script_module.load("probe_repr")
TASK = "cartpole-balance"   # the debug preset's


# Both `make test-slow` (48 s in CI's suite): a diagnostic script's, not the package's.
@pytest.mark.slow
def test_policy_probe_reads_each_seed_of_an_export(tmp_path):
  cfg = config.load("debug", seeds=2)
  data, env = probe_repr.collect(TASK, 3, 20, None, 0)
  agent = program.make_agent(cfg, env)
  keys = jax.random.split(jax.random.PRNGKey(3), 2)
  params = jax.vmap(agent.init)(keys).params
  export.write(str(tmp_path), {"config": cfg.json_dict(), "iteration": 3,
                               "env_steps": 120}, params, keys)
  mask = np.random.default_rng(0).random(3 * 21) < 0.2
  rows = probe_repr.probe_policy(str(tmp_path), "latest", TASK, data, env, mask, (2,))
  assert [r["seed"] for r in rows] == [0, 1]
  assert rows[0]["updates"] == 3 * cfg.updates_per_iter and rows[0]["env_steps"] == 120
  latents = jax.jit(lambda p, b: probe_repr.open_loop_latents(agent, p, b, (2,)))
  for i, row in enumerate(rows):
    want = probe_repr.probe(latents, jax.tree.map(lambda x: x[i], params), data, mask)
    assert {k: row[k] for k in want} == pytest.approx(want, rel=1e-6), i
  assert rows[0]["r2/qpos"] != rows[1]["r2/qpos"]        # two seeds, two parameter sets
  with pytest.raises(ValueError, match="cartpole-balance"):
    probe_repr.probe_policy(str(tmp_path), "latest", "walker-walk", data, env, mask)


@pytest.mark.slow
def test_policy_of_another_task_is_refused_before_collecting(tmp_path, monkeypatch, capsys):
  cfg = config.load("debug", seeds=1)
  env = program.make_env(cfg, "train")        # the agent's action size; no frames needed
  params = jax.vmap(program.make_agent(cfg, env).init)(jax.random.split(jax.random.PRNGKey(0), 1)).params
  export.write(str(tmp_path / "x"), {"config": cfg.json_dict(), "iteration": 1, "env_steps": 40},
               params, jax.random.split(jax.random.PRNGKey(0), 1))

  def no_collect(*args):
    raise AssertionError("collected frames before checking --policy's task")
  monkeypatch.setattr(probe_repr, "collect", no_collect)
  for logdir, message in ((tmp_path / "x", "is a run of 'cartpole-balance'"),
                          (tmp_path / "missing", "does not exist")):
    with pytest.raises(SystemExit):
      probe_repr.main(["--task", "walker-walk", "--policy", str(logdir),
                       "--out", str(tmp_path / "p.json")])
    assert message in capsys.readouterr().err


def test_grad_terms_split_the_model_loss_gradient():
  """term_grads: the I(O;Z) and constraint terms' gradients sum to minus the model loss's (the
  loss is -(obs + constraint)); above the free nats the constraint carries the KL's gradient to
  the prior's head, below them it carries none while the unclipped KL's would be nonzero."""
  from mjx_infopower import agents
  from mjx_infopower.agents import world_model
  from tests.test_agents import OBS, A, make_batch
  batch, key = make_batch(), jax.random.PRNGKey(3)
  for free in (0.0, 1e6):
    agent = agents.make("infopower-nwj", OBS, A, free_nats=free, **agents.DEBUG_OVERRIDES)
    ts = agent.init(jax.random.PRNGKey(0))

    @jax.jit
    def both(params):
      loss = lambda m: world_model.model_loss(agent.nets, agent.config, m, params["actor"], batch,
                                              ts.lam, ts.c0, key)[0]
      return probe_repr.term_grads(agent, params, batch, ts.lam, ts.c0, key), jax.grad(loss)(
          params["model"])
    (grads, metrics), loss_grad = both(ts.params)
    for g_obs, g_c, g_loss in zip(*(jax.tree.leaves(t) for t in (grads["obs"], grads["constraint"],
                                                                   loss_grad))):
      np.testing.assert_allclose(np.asarray(g_obs + g_c), -np.asarray(g_loss), rtol=1e-4, atol=1e-6)
    head = lambda g: np.concatenate([np.ravel(x) for k in ("img_hidden", "img_stats")
                                     for x in jax.tree.leaves(g["rssm"]["params"][k])])
    assert np.abs(head(grads["kl"])).max() > 0
    assert (np.abs(head(grads["constraint"])).max() > 0) == (free == 0.0), free
  # grad_term_norms averages each term's norm (encoder, RSSM) and the KL over the batches
  scaled = [jax.tree.map(lambda x, c=c: c * x, grads) for c in (1.0, 3.0)]
  calls = iter([(scaled[0], {"loss/kl": 0.5}), (scaled[1], {"loss/kl": 1.5})])
  norms = probe_repr.grad_term_norms(lambda *args: next(calls), ts.params, [batch, batch], 1.0, 0.0)
  assert norms["grad/kl_value"] == 1.0
  enc = float(np.sqrt(sum(np.sum(np.square(x)) for x in jax.tree.leaves(grads["obs"]["encoder"]))))
  assert norms["grad/obs/encoder"] == pytest.approx(2.0 * enc, rel=1e-5)
  assert set(norms) == {f"grad/{t}/{p}" for t in probe_repr.GRAD_TERMS
                        for p in ("encoder", "rssm")} | {"grad/kl_value"}
