"""Sweeps: every paper experiment plans its runs; Table 1's levels share one program per variant
(seeds x levels vmapped through per-seed levels); --scale shrinks env steps."""
import argparse
import json

import pytest

from mjx_infopower.train import sweeps


@pytest.mark.parametrize("name", sorted(sweeps.SWEEPS))
def test_every_sweep_plans_valid_configs(name):
  runs = sweeps.plan(name, seeds=4, scale=0.01, preset=None, overrides={})
  assert runs
  rows = sum(len(labels) for _, labels, _ in runs)
  assert rows == len(sweeps.SWEEPS[name].rows)
  fraction = sweeps.SWEEPS[name].steps_fraction          # Table 2 stops at 800k
  for _, _, cfg in runs:
    assert cfg.env_steps == round(10_000 * fraction) and cfg.seeds % 4 == 0
    assert cfg.eval_every == 100                         # scaled too: the scaled columns get evals
  headers = [h for h, _, _ in sweeps.columns(name, 0.01)]
  assert "Rew@10k" in headers or "Rew@8k" in headers, headers


def test_levels_are_vmapped_together():
  runs = sweeps.plan("levels", seeds=2, scale=1.0, preset="debug", overrides={})
  assert len(runs) == 3                                  # one program per variant
  _, labels, cfg = runs[0]
  assert cfg.seeds == 6 and cfg.per_seed == {"level": [1, 1, 2, 2, 3, 3]}
  assert [lv for _, lv in labels] == ["L1", "L2", "L3"]


def test_sweeps_follow_the_papers_rows():
  assert {t for (t, _), _ in sweeps.SWEEPS["main"].rows} == set(sweeps.FIG5_TASKS)
  assert len(sweeps.FIG5_TASKS) == 8 and "quadruped-run" in sweeps.FIG5_TASKS   # appendix's list
  gray = [cfg for _, _, cfg in sweeps.plan("grayscale", 4, 1.0, None, {})]
  assert all(c.grayscale and c.agent_fraction == 0.0 and c.env_steps == 800_000 for c in gray)
  assert [label for label, _ in sweeps.SWEEPS["ablations"].rows][:3] == [
      ("dreamer", "BA"), ("c-dreamer", "NCE"), ("nongenerative-dreamer", "NWJ")]


def test_config_flags_reach_every_run_but_not_the_sweeps_own_fields(tmp_path):
  p = argparse.ArgumentParser()
  sweeps.add_arguments(p)
  args = p.parse_args(["grayscale", "--video-dir", str(tmp_path), "--eval-episodes", "5",
                       "--agent", "free_nats=2"])
  over = sweeps.overrides_from_args(args)
  assert over == {"video_dir": str(tmp_path), "eval_episodes": 5, "agent": {"free_nats": 2}}
  runs = sweeps.plan("grayscale", args.seeds, 1.0, None, over)
  assert all(c.video_dir == str(tmp_path) and c.eval_episodes == 5 for _, _, c in runs)
  with pytest.raises(SystemExit):                        # the sweep sets the task itself
    p.parse_args(["grayscale", "--task", "walker-walk"])
  with pytest.raises(ValueError, match="sets \\['level'\\]"):
    sweeps.plan("levels", 4, 1.0, None, {"level": 2})


def _fake_loop_run(cfg, logdir, resume=False):
  """What loop.run leaves behind, at the real eval schedule: config.json, metrics.jsonl and a
  finished summary. eval/return = 100 x variant index + 10 x level + seed index."""
  import os
  from mjx_infopower.train import logs
  os.makedirs(logdir, exist_ok=True)
  with open(os.path.join(logdir, "config.json"), "w") as f:
    f.write(cfg.to_json())
  L, per_iter = 500, cfg.env_steps_per_iteration(500)
  steps = [cfg.prefill_env_steps(L) + per_iter * i for i in range(0, cfg.num_iterations(L) + 1, cfg.eval_period(L))]
  v = sweeps.BASELINES.index(cfg.variant)
  levels = cfg.per_seed.get("level", [cfg.level] * cfg.seeds)
  with logs.RunLogger(logdir, tensorboard=False) as logger:
    for i in range(cfg.seeds):
      for st in steps:
        logger.write({"seed": i, "env_steps": st, "eval/return": 100.0 * v + 10 * levels[i] + i,
                      "sim": 0.1 * v + 0.01 * i, "hp/level": levels[i]})
  with open(os.path.join(logdir, "summary.json"), "w") as f:
    json.dump({"finished": True}, f)
  return {"finished": True}


def test_levels_table_is_scaled_bolded_per_level_and_in_the_papers_order(tmp_path, monkeypatch):
  from mjx_infopower.train import loop, plots
  monkeypatch.setattr(loop, "run", _fake_loop_run)
  p = argparse.ArgumentParser()
  sweeps.add_arguments(p)
  root = tmp_path / "s"
  args = p.parse_args(["levels", "--seeds", "2", "--scale", "0.01", "--logdir", str(root)])
  assert sweeps.main(args) == 0
  lines = (root / "table.md").read_text().splitlines()
  assert lines[0] == "| Name | Levels | Rew@5k | Rew@10k | Sim@5k | Sim@10k | Seeds |"
  body = [l.split(" | ") for l in lines[2:11]]
  assert [(r[0][2:], r[1]) for r in body] == [(v, f"L{lv}") for lv in (1, 2, 3) for v in sweeps.BASELINES]
  for r in body:
    assert r[2] == "–"                                     # 5k is before the 7k prefill ends
    v, lv = sweeps.BASELINES.index(r[0][2:]), int(r[1][1])
    mean = 100 * v + 10 * lv + 2 * (lv - 1) + 0.5          # seed indices 2 lv - 2, 2 lv - 1
    assert r[3].strip("*") == f"{mean:.0f} ± 0", r
    assert r[3].startswith("**") == (v == 2)                # the best within each level, not overall
  assert "DBC" in lines[-1] and "ddof 0" in lines[-1]
  # The curves tell the levels apart (12 seeds of one run are not pooled).
  drawn = plots.learning_curves(str(root), None, group_by=("task", "variant", "distractor", "level"))
  assert len(drawn["eval/return"]) == 9 and {int(c["n"].max()) for c in drawn["eval/return"].values()} == {2}
  assert (root / "curves.png").is_file()


def test_bad_sweep_name_or_scale_is_refused():
  with pytest.raises(ValueError, match="unknown sweep 'fig9'"):
    sweeps.plan("fig9", seeds=4, scale=1.0, preset=None, overrides={})
  for scale in (0.0, -1.0):
    with pytest.raises(ValueError, match="--scale must be > 0"):
      sweeps.plan("clean", seeds=4, scale=scale, preset=None, overrides={})


def test_dry_run_lists_and_runs_nothing(tmp_path, capsys):
  p = argparse.ArgumentParser()
  sweeps.add_arguments(p)
  args = p.parse_args(["clean", "--dry-run", "--scale", "0.001", "--logdir", str(tmp_path / "s")])
  assert sweeps.main(args) == 0
  out = capsys.readouterr().out
  assert out.count("\n") == len(sweeps.SWEEPS["clean"].rows) and "env_steps=1,000" in out
  assert not (tmp_path / "s").exists()


def test_resume_skips_only_finished_runs(tmp_path):
  run = tmp_path / "r"
  assert sweeps.run_action(str(run), resume=True) == "new"          # nothing there yet
  run.mkdir()
  assert sweeps.run_action(str(run), resume=False) == "new"         # loop.run will refuse it
  assert sweeps.run_action(str(run), resume=True) == "resume"       # killed before a summary
  (run / "summary.json").write_text(json.dumps({"finished": False}))  # stopped by Ctrl-C
  assert sweeps.run_action(str(run), resume=True) == "resume"
  (run / "summary.json").write_text('{"finish')                     # cut short: the run rewrites it
  assert sweeps.run_action(str(run), resume=True) == "resume"
  (run / "summary.json").write_text(json.dumps({"finished": True}))
  assert sweeps.run_action(str(run), resume=True) == "skip"
  # with the planned config: skipped only if the finished run was made with it
  cfg = sweeps.plan("clean", 4, 0.001, "debug", {})[0][2]
  (run / "config.json").write_text(cfg.to_json())
  assert sweeps.run_action(str(run), resume=True, cfg=cfg) == "skip"
  other = sweeps.plan("clean", 2, 0.001, "debug", {})[0][2]     # --seeds changed
  assert sweeps.run_action(str(run), resume=True, cfg=other) == "resume"   # loop.run names it


def test_a_stopped_run_stops_the_sweep(tmp_path, monkeypatch, capsys):
  """Ctrl-C / SIGTERM during one run: loop.run checkpoints and returns unfinished; the sweep must
  not go on to the next run (a second signal there would leave a run with no checkpoint)."""
  from mjx_infopower.train import loop
  calls = []

  def stopped_run(cfg, logdir, resume=False):
    calls.append(logdir)
    return {"finished": False}

  monkeypatch.setattr(loop, "run", stopped_run)
  p = argparse.ArgumentParser()
  sweeps.add_arguments(p)
  args = p.parse_args(["clean", "--scale", "0.001", "--preset", "debug", "--logdir", str(tmp_path / "s")])
  assert sweeps.main(args) == 130
  assert len(calls) == 1 and len(sweeps.plan("clean", 4, 0.001, "debug", {})) > 1
  assert "--resume" in capsys.readouterr().out


def test_existing_run_dir_without_resume_is_a_clear_error(tmp_path, capsys):
  p = argparse.ArgumentParser()
  sweeps.add_arguments(p)
  root = tmp_path / "s"
  first = sweeps.plan("clean", 4, 0.001, "debug", {})[0][0]
  (root / first).mkdir(parents=True)
  (root / first / "metrics.jsonl").write_text("{}\n")
  args = p.parse_args(["clean", "--scale", "0.001", "--preset", "debug", "--logdir", str(root)])
  assert sweeps.main(args) == 2
  assert "already exists" in capsys.readouterr().err
  assert (root / first / "metrics.jsonl").read_text() == "{}\n"


def test_agent_fraction_reaches_the_env():
  """Table 2's runs (agent_fraction 0) show the videos alone, no agent-behind-agent recordings."""
  from mjx_infopower.train import config as config_lib, program
  cfg = config_lib.load("debug", distractor="natural", grayscale=True, agent_fraction=0.0)
  env = program.make_env(cfg, "test")
  assert dict(env.config.distractor_options) == {"agent_fraction": 0.0}
  assert env.distractor.names and all(n.startswith("procedural-") for n in env.distractor.names)
  with pytest.raises(ValueError, match="agent_fraction must be in"):
    config_lib.load("debug", agent_fraction=1.5)
