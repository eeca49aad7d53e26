"""scripts/probe_repr.py --policy: a run's exported parameters, probed on fresh frames, give each
seed's readout of exactly those parameters; a run of another task is refused."""
import jax
import numpy as np
import pytest

from mjx_infopower.train import config, export, program
from tests import script_module

probe_repr = script_module.load("probe_repr")
TASK = "cartpole-balance"   # the debug preset's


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


def test_policy_of_another_task_is_refused_before_collecting(tmp_path, monkeypatch, capsys):
  cfg = config.load("debug", seeds=1)
  data, env = probe_repr.collect(TASK, 1, 4, None, 0)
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
