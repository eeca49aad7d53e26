"""scripts/bench_env.py's row plan: rows in order, one reset program per (task, batch,
composited?), its programs compiled in a thread pool (--compile-workers). Kept small: one batch
size, two rows (73 s in CI with two batch sizes)."""
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_rows_share_one_reset_per_batch_and_compile_in_a_pool(tmp_path):
  out = tmp_path / "env.json"
  r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "bench_env.py"),
                      "--tasks", "cartpole-balance_sparse", "--batch-sizes", "1", "--modes", "physics,render",
                      "--image-size", "16", "--steps", "2", "--repeats", "1", "--dm-control-steps", "0",
                      "--warp-steps", "0", "--compile-workers", "2", "--out", str(out)],
                     cwd=ROOT, capture_output=True, text=True, timeout=600)
  assert r.returncode == 0, r.stderr[-3000:]
  d = json.loads(out.read_text())
  assert d["unavailable"] == []
  rows = d["rows"]
  assert [(x["mode"], x["batch"]) for x in rows] == [("physics", 1), ("render", 1)]
  assert all(x["frames_per_s"] > 0 and x["compile_s"] > 0 and x["make_s"] > 0 and x["compile_workers"] == 2
             for x in rows)
  # the render row reuses the physics row's reset (the same compiled program, so the same time)
  assert rows[1]["reset_compile_s"] == rows[0]["reset_compile_s"]
  # each phase is printed as it ends (a row cut by a time limit still says where its time went)
  assert "cartpole-balance_sparse render B=1 step: compiled in" in r.stderr, r.stderr[-2000:]


def test_an_unknown_mode_is_refused_before_anything_runs(tmp_path):
  out = tmp_path / "env.json"
  r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "bench_env.py"), "--modes", "physics,composit",
                      "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=120)
  assert r.returncode == 2 and "unknown --modes ['composit']" in r.stderr, r.stderr[-2000:]
  assert not out.exists()
