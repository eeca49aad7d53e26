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
  for _, _, cfg in runs:
    assert cfg.env_steps == 10_000 and cfg.seeds % 4 == 0


def test_levels_are_vmapped_together():
  runs = sweeps.plan("levels", seeds=2, scale=1.0, preset="debug", overrides={})
  assert len(runs) == 4                                  # one program per variant
  _, labels, cfg = runs[0]
  assert cfg.seeds == 6 and cfg.per_seed == {"level": [1, 1, 2, 2, 3, 3]}
  assert [lv for _, lv in labels] == ["L1", "L2", "L3"]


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
