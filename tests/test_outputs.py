"""The scripts' result files: an existing --out is refused unless --overwrite (mjx_infopower/outputs.py)."""
import argparse
import os
import subprocess
import sys

import pytest

from mjx_infopower import outputs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _parser():
  p = argparse.ArgumentParser(prog="x")
  p.add_argument("--out", default=None)
  outputs.add_overwrite_flag(p)
  return p


def test_existing_output_is_refused_unless_overwrite(tmp_path, capsys):
  path = tmp_path / "r.json"
  p = _parser()
  outputs.check_new(p, p.parse_args(["--out", str(path)]), str(path))     # new: fine
  outputs.check_new(p, p.parse_args([]), None)                             # no output asked for
  path.write_text("{}")
  with pytest.raises(SystemExit) as e:
    outputs.check_new(p, p.parse_args(["--out", str(path)]), str(path))
  assert e.value.code == 2 and f"{path} already exists" in capsys.readouterr().err
  outputs.check_new(p, p.parse_args(["--out", str(path), "--overwrite"]), str(path))
  assert path.read_text() == "{}"


def test_refuse_existing_raises_naming_the_path_unless_overwrite(tmp_path):
  path = tmp_path / "r.mp4"
  outputs.refuse_existing(False, str(tmp_path / "new.json"), None)          # nothing there: fine
  path.write_text("kept")
  with pytest.raises(FileExistsError, match=f"{path} already exists"):
    outputs.refuse_existing(False, str(tmp_path / "new.json"), str(path))
  outputs.refuse_existing(True, str(path))
  assert path.read_text() == "kept"


def test_a_benchmark_script_refuses_before_running(tmp_path):
  path = tmp_path / "results.json"
  path.write_text("kept")
  r = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "bench_env.py"), "--out", str(path)],
                     cwd=ROOT, capture_output=True, text=True, timeout=120)
  assert r.returncode == 2 and "already exists" in r.stderr, r.stderr[-2000:]
  assert path.read_text() == "kept"
