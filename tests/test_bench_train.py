"""scripts/bench_train.py on the fake env/agent: the row's projection, and a call cut while the
eval program compiles still leaves the updates' and collection's timings in the JSON."""
import json

import pytest

from tests import script_module
from tests.test_train_fakes import FakeAgent, FakeEnv

bench_train = script_module.load("bench_train")
ARGS = ["--seeds", "1", "--repeats", "1", "--set", "image_size=8", "--set", "episode_steps=0",
        "--set", "env_steps=60", "--set", "prefill_episodes=2", "--set", "updates_per_iter=3",
        "--set", "batch_size=2", "--set", "seq_len=4", "--set", "eval_every=12",
        "--set", "sim_points=5", "--preset", "debug"]


@pytest.fixture
def fakes(monkeypatch):
  monkeypatch.setattr(bench_train.program, "make_env", lambda cfg, split: FakeEnv())
  monkeypatch.setattr(bench_train.program, "make_agent", lambda cfg, env: FakeAgent())


def test_row_projects_every_phase(fakes, tmp_path):
  out = tmp_path / "r.json"
  bench_train.main(ARGS + ["--out", str(out)])
  (row,) = json.loads(out.read_text())["results"]
  assert row["evaluated"] and row["evals"] > 0 and row["eval_s_per_call"] > 0
  expect = (row["iterations"] * (row["updates_s_per_iteration"] + row["collect_s_per_iteration"])
            + 2 * row["collect_s_per_iteration"] + row["evals"] * row["eval_s_per_call"]) / 60
  assert row["projected_minutes"] == pytest.approx(expect)   # 2 prefill rounds of one episode


def test_a_call_cut_in_the_eval_phase_keeps_the_other_phases(fakes, tmp_path, monkeypatch):
  out = tmp_path / "r.json"
  timed = bench_train._time

  def cut_at_eval(fn, state, repeats, name, returns_state=True):
    if name == "eval":
      raise KeyboardInterrupt("the call's time limit")
    return timed(fn, state, repeats, name, returns_state)

  monkeypatch.setattr(bench_train, "_time", cut_at_eval)
  with pytest.raises(KeyboardInterrupt):
    bench_train.main(ARGS + ["--out", str(out)])
  (row,) = json.loads(out.read_text())["results"]
  assert not row["evaluated"] and row["evals"] == 0
  assert row["updates_s_per_iteration"] > 0 and row["collect_s_per_iteration"] > 0
  assert row["projected_minutes_for_1M_env_steps"] > 0


@pytest.mark.slow   # `make test-slow`: the script's in-stream branch (~10 s)
def test_evaluations_in_the_stream_cost_their_start_finish_and_one_drain(fakes, tmp_path):
  out = tmp_path / "r.json"
  bench_train.main(ARGS + ["--set", "envs_per_seed=2", "--set", "collect_steps=4",
                           "--set", "eval_in_stream=true", "--out", str(out)])
  (row,) = json.loads(out.read_text())["results"]
  assert row["eval_in_stream"] and row["eval_s_per_call"] > 0 and row["evaluated"] is True
  # the drain's seconds, not a flag (the forty-fifth session's rows had the two swapped)
  assert type(row["eval_drain_s"]) is float and row["eval_drain_s"] > 0
  prefill = 7 / 4      # the prefill's ticks per env (2 episodes of 7 frames over 2 envs) per collect
  expect = (row["iterations"] * (row["updates_s_per_iteration"] + row["collect_s_per_iteration"])
            + prefill * row["collect_s_per_iteration"] + row["evals"] * row["eval_s_per_call"]
            + row["eval_drain_s"]) / 60
  assert row["projected_minutes"] == pytest.approx(expect)


def test_compile_ahead_compiles_every_phase_before_the_first_is_timed(fakes, tmp_path, monkeypatch):
  out = tmp_path / "r.json"
  started, timed = [], []
  ahead, time_ = bench_train.loop.compile_ahead, bench_train._time

  def spy_ahead(jitted, abstract, check=None):
    started.append(len(timed))             # how many phases had been timed when it was submitted
    return ahead(jitted, abstract, check)

  def spy_time(fn, state, repeats, name, returns_state=True):
    timed.append(name)
    return time_(fn, state, repeats, name, returns_state)

  monkeypatch.setattr(bench_train.loop, "compile_ahead", spy_ahead)
  monkeypatch.setattr(bench_train, "_time", spy_time)
  bench_train.main(ARGS + ["--compile-ahead", "--out", str(out)])
  (row,) = json.loads(out.read_text())["results"]
  assert started == [0, 0, 0] and timed == ["updates", "collect", "eval"]   # updates, collect, eval
  assert row["compile_ahead"] is True and row["evaluated"] and row["eval_s_per_call"] > 0
