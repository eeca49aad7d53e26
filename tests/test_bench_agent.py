"""scripts/bench_agent.py --compile-workers: rows compile in groups and are timed in the grid's
order, and no compile runs while a row is timed (fakes in place of the agent: no XLA here)."""
import json
import threading
import time

import pytest

from tests import script_module

bench_agent = script_module.load("bench_agent")


@pytest.mark.parametrize("workers", [1, 2])
def test_rows_compile_in_groups_and_are_timed_with_no_compile_running(tmp_path, monkeypatch, workers):
  events, lock = [], threading.Lock()

  def note(what, row, t0):
    with lock:
      events.append((what, row, t0, time.perf_counter()))

  def fake_prepare(variant, dtype, seeds, args, overrides, pool):
    def compile_():
      t0 = time.perf_counter()
      time.sleep(0.2)
      note("compile", (variant, seeds), t0)
      return None, 0.2
    return {"variant": variant, "dtype": dtype, "seeds": seeds, "compiled": pool.submit(compile_)}

  def fake_measure(q, args):
    q["compiled"].result()
    t0 = time.perf_counter()
    time.sleep(0.05)
    note("measure", (q["variant"], q["seeds"]), t0)
    return {"variant": q["variant"], "dtype": q["dtype"], "seeds": max(q["seeds"], 1),
            "vmapped": bool(q["seeds"]), "updates_per_s": 1.0, "seed_updates_per_s": 1.0,
            "ms_per_update": 1e3, "compile_s": 0.2}

  monkeypatch.setattr(bench_agent, "prepare_one", fake_prepare)
  monkeypatch.setattr(bench_agent, "measure_one", fake_measure)
  out = tmp_path / "r.json"
  bench_agent.main(["--variants", "infopower-nwj,dreamer", "--dtypes", "float32", "--seeds", "2",
                    "--no-flops", "--compile-workers", str(workers), "--out", str(out)])
  grid = [("infopower-nwj", 0), ("infopower-nwj", 2), ("dreamer", 0), ("dreamer", 2)]
  assert [e[1] for e in events if e[0] == "measure"] == grid               # timed in grid order
  rows = json.loads(out.read_text())["rows"]
  assert [(r["variant"], r["seeds"] if r["vmapped"] else 0) for r in rows] == grid
  compiles = [e for e in events if e[0] == "compile"]
  for _, row, m0, m1 in (e for e in events if e[0] == "measure"):
    assert all(c1 <= m0 or c0 >= m1 for _, _, c0, c1 in compiles), f"a compile ran while {row} was timed"
  start = {row: c0 for _, row, c0, _ in compiles}
  end = {row: c1 for _, row, _, c1 in compiles}
  overlapped = start[grid[1]] < end[grid[0]]       # the second row's compile began before the first's ended
  assert overlapped == (workers > 1)


def test_each_rows_flop_count_is_its_own_options(tmp_path, monkeypatch):
  """The TFLOP/s column divides by the FLOPs of the row's own configuration: rows with another
  hoist or dense_align get the count of theirs (the count once came from the base overrides for
  every row, so a :h or :a64 row reported the default's), counted once per configuration."""
  calls = []

  def fake_flops(variant, args, overrides, seeds=0):
    calls.append((variant, overrides["hoist_scan_grads"], overrides["dense_align"]))
    return 1e9 * (1 + overrides["hoist_scan_grads"] + overrides["dense_align"])

  monkeypatch.setattr(bench_agent, "update_flops", fake_flops)
  monkeypatch.setattr(bench_agent, "prepare_one", lambda variant, dtype, seeds, args, overrides, pool:
                      {"variant": variant, "dtype": dtype, "seeds": seeds,
                       "compiled": pool.submit(lambda: None)})
  monkeypatch.setattr(bench_agent, "measure_one", lambda q, args: {
      "variant": q["variant"], "dtype": q["dtype"], "seeds": max(q["seeds"], 1),
      "vmapped": bool(q["seeds"]), "updates_per_s": 2.0, "seed_updates_per_s": 2.0,
      "ms_per_update": 500.0, "compile_s": 0.1})
  out = tmp_path / "r.json"
  bench_agent.main(["--variants", "infopower-nwj", "--dtypes", "float32", "--seeds", "2",
                    "--hoist", "0,1", "--align", "0,64", "--out", str(out)])
  result = json.loads(out.read_text())
  rows = result["rows"]
  assert len(rows) == 8 and len(calls) == 4 == len(set(calls))   # one count per configuration
  for r in rows:
    want = 1e9 * (1 + r["hoist_scan_grads"] + r["dense_align"])
    assert r["flops_per_seed_update"] == want and r["tflops_per_s"] == want * 2.0 / 1e12, r
  assert set(result["meta"]["flops_per_seed_update"]) == {
      "infopower-nwj", "infopower-nwj:h", "infopower-nwj:a64", "infopower-nwj:h:a64"}
