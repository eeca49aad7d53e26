"""`mjx-infopower eval` on a fake-env run: reproduces the run's own last evaluation from its
checkpoint, evaluates under other settings without touching the run, refuses to overwrite, and
names a missing checkpoint."""
import argparse
import json
import os

import pytest

from mjx_infopower.train import config
from mjx_infopower.train import eval_cli
from mjx_infopower.train import logs
from mjx_infopower.train import loop
from tests.test_train_run import SMALL, _factories


def _args(*argv):
  p = argparse.ArgumentParser()
  eval_cli.add_arguments(p)
  return p.parse_args(list(argv))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
  logdir = str(tmp_path_factory.mktemp("evalrun") / "run")
  loop.run(config.load("debug", **{**SMALL, "video": False}), logdir, **_factories())
  return logdir


def _snapshot(logdir):
  out = {}
  for dirpath, _, files in os.walk(logdir):
    if os.path.basename(dirpath) == "evals":
      continue
    for name in files:
      with open(os.path.join(dirpath, name), "rb") as f:
        out[os.path.join(dirpath, name)] = f.read()
  return out


def test_eval_reproduces_the_runs_last_evaluation(run_dir, capsys):
  before = _snapshot(run_dir)
  assert eval_cli.main(_args("--logdir", run_dir), **_factories()) == 0
  name = "iter_00000005_none_test_1ep.json"   # SMALL: 5 iterations; the debug preset's distractor
  with open(os.path.join(run_dir, "evals", name)) as f:
    res = json.load(f)
  last = [r for r in logs.read_metrics(run_dir) if r["iteration"] == res["iteration"]]
  assert [r["seed"] for r in last] == [p["seed"] for p in res["per_seed"]] == [0, 1]
  for rec, got in zip(last, res["per_seed"]):
    assert got["eval/return"] == pytest.approx(rec["eval/return"], rel=1e-5, abs=1e-5)
    assert got["sim"] == pytest.approx(rec["sim"], rel=1e-5, abs=1e-5)
    assert got["episode_returns"] == pytest.approx([got["eval/return"]])
  assert os.path.exists(os.path.join(run_dir, "evals", name[:-5] + ".mp4"))
  assert "mean return" in capsys.readouterr().out
  assert _snapshot(run_dir) == before      # the run's own files are untouched

  # the same output again is refused, naming it; --overwrite replaces it
  assert eval_cli.main(_args("--logdir", run_dir), **_factories()) == 2
  assert "already exists" in capsys.readouterr().err
  assert eval_cli.main(_args("--logdir", run_dir, "--overwrite", "--no-video"), **_factories()) == 0


def test_eval_under_other_settings(run_dir):
  out = os.path.join(os.path.dirname(run_dir), "l1.json")
  # the fake env draws level/3 brightness, so a lower level is a different observation
  assert eval_cli.main(_args("--logdir", run_dir, "--level", "1", "--episodes", "3", "--eval-seed", "7",
                             "--checkpoint", "4", "--distractor", "natural", "--out", out, "--no-video"), **_factories()) == 0
  with open(out) as f:
    res = json.load(f)
  assert res["iteration"] == 4 and res["evaluated_with"]["levels"] == [1, 1]
  assert res["evaluated_with"]["distractor"] == "natural" and res["trained_with"]["distractor"] == "none"
  assert res["evaluated_with"]["episodes"] == 3 and res["evaluated_with"]["eval_seed"] == 7
  for p in res["per_seed"]:
    assert len(p["episode_returns"]) == 3
    assert p["eval/return"] == pytest.approx(sum(p["episode_returns"]) / 3, rel=1e-5)
  assert not os.path.exists(out[:-5] + ".mp4")
  # the same keys at the run's level 3: other observations, so other latents and actions
  out3 = os.path.join(os.path.dirname(run_dir), "l3.json")
  assert eval_cli.main(_args("--logdir", run_dir, "--level", "3", "--episodes", "3", "--eval-seed", "7",
                             "--checkpoint", "4", "--distractor", "natural", "--out", out3, "--no-video"),
                       **_factories()) == 0
  with open(out3) as f:
    res3 = json.load(f)
  assert [p["episode_returns"] for p in res3["per_seed"]] != [p["episode_returns"] for p in res["per_seed"]]


def test_eval_errors_name_the_problem(run_dir, tmp_path, capsys):
  assert eval_cli.main(_args("--logdir", run_dir, "--checkpoint", "3"), **_factories()) == 2
  err = capsys.readouterr().err
  assert "no complete checkpoint of iteration 3" in err and "[4, 5]" in err
  assert eval_cli.main(_args("--logdir", str(tmp_path / "nope")), **_factories()) == 2
  assert "does not exist" in capsys.readouterr().err
  assert eval_cli.main(_args("--logdir", run_dir, "--level", "5"), **_factories()) == 2
  assert "level" in capsys.readouterr().err


def test_eval_without_orbax_partial_restore_restores_all(run_dir, tmp_path, monkeypatch):
  """An orbax whose PyTreeRestore lacks `partial_restore`: the whole state is restored instead,
  with the same result."""
  from mjx_infopower.train import checkpoint
  real = checkpoint.ocp.args.PyTreeRestore

  def old_orbax(*a, partial_restore=None, **kw):
    if partial_restore is not None:
      raise TypeError("unexpected keyword argument 'partial_restore'")
    return real(*a, **kw)
  full = []
  real_restore = checkpoint.restore
  monkeypatch.setattr(checkpoint, "restore", lambda *a: full.append(a) or real_restore(*a))
  outs = []
  for name, patch in (("partial", False), ("all", True)):
    if patch:
      assert not full
      monkeypatch.setattr(checkpoint.ocp.args, "PyTreeRestore", old_orbax)
    out = str(tmp_path / f"{name}.json")
    assert eval_cli.main(_args("--logdir", run_dir, "--out", out, "--no-video"), **_factories()) == 0
    with open(out) as f:
      outs.append(json.load(f)["per_seed"])
  assert len(full) == 1 and outs[0] == outs[1]


def test_export_holds_the_policy_alone_and_evaluates_as_the_checkpoint(run_dir, tmp_path, capsys):
  """`mjx-infopower export` writes one params file per seed and export.json; `eval` of the export
  gives the checkpoint's eval exactly (same params, same keys); an existing export is refused,
  and a truncated or foreign params file, or another iteration, is a clear error."""
  from mjx_infopower.train import export

  def export_args(*argv):
    p = argparse.ArgumentParser()
    export.add_arguments(p)
    return p.parse_args(list(argv))
  out = str(tmp_path / "policy")
  assert export.main(export_args("--logdir", run_dir, "--out", out), **_factories()) == 0
  assert sorted(os.listdir(out)) == ["export.json", "params_seed0.msgpack", "params_seed1.msgpack"]
  assert "2 seed(s): 3 files" in capsys.readouterr().out
  assert export.main(export_args("--logdir", run_dir, "--out", out), **_factories()) == 2
  assert "already exists" in capsys.readouterr().err

  got = {}
  for name, logdir in (("checkpoint", run_dir), ("export", out)):
    path = str(tmp_path / f"{name}.json")
    assert eval_cli.main(_args("--logdir", logdir, "--out", path, "--no-video"), **_factories()) == 0
    with open(path) as f:
      got[name] = json.load(f)
  assert got["export"]["per_seed"] == got["checkpoint"]["per_seed"]
  assert got["export"]["iteration"] == got["checkpoint"]["iteration"] == 5

  assert eval_cli.main(_args("--logdir", out, "--checkpoint", "4", "--no-video"), **_factories()) == 2
  assert "holds iteration 5 only" in capsys.readouterr().err
  with open(os.path.join(out, "params_seed1.msgpack"), "r+b") as f:
    f.truncate(100)
  assert eval_cli.main(_args("--logdir", out, "--out", str(tmp_path / "t.json"), "--no-video"),
                       **_factories()) == 2
  assert "params_seed1.msgpack is unreadable" in capsys.readouterr().err
  from flax import serialization                    # seed 1's file replaced by parameters of
  with open(os.path.join(out, "params_seed0.msgpack"), "rb") as f:   # other shapes
    tree = serialization.msgpack_restore(f.read())
  tree = {k: v[..., :1] for k, v in tree.items()}
  with open(os.path.join(out, "params_seed1.msgpack"), "wb") as f:
    f.write(serialization.msgpack_serialize(tree))
  assert eval_cli.main(_args("--logdir", out, "--out", str(tmp_path / "o.json"), "--no-video"),
                       **_factories()) == 2
  assert "params_seed1.msgpack holds parameters of other shapes" in capsys.readouterr().err


def test_export_round_trips_the_real_agents_parameters(tmp_path):
  """The real agent's nested parameter tree (2 seeds, tiny sizes) comes back from an export leaf
  for leaf, with its keys."""
  import jax
  import numpy as np
  from mjx_infopower import agents
  from mjx_infopower.train import export
  from mjx_infopower.train import sharding
  agent = agents.make("infopower-nwj", (16, 16, 3), 2, **agents.DEBUG_OVERRIDES)
  keys = jax.vmap(jax.random.PRNGKey)(np.arange(2))
  params = jax.vmap(agent.init)(keys).params
  meta = {"config": config.load("debug").json_dict(), "iteration": 7, "env_steps": 140}
  export.write(str(tmp_path), meta, params, keys)
  back = export.read(str(tmp_path), jax.eval_shape(agent.init, keys[0]).params,
                     sharding.make_mesh(2))
  assert jax.tree.structure(back["params"]) == jax.tree.structure(params)
  jax.tree.map(np.testing.assert_array_equal, back["params"], params)
  np.testing.assert_array_equal(back["rng"], keys)
  assert export.read_meta(str(tmp_path), "7")["env_steps"] == 140
