"""scripts/gpu_learn.sh on the CPU, with a stub `python3` in place of the training CLI: runners
start detached, and STOP ends one run's runner (its train process gets SIGTERM, as a run that then
checkpoints and writes its summary) while the other keeps running."""
import json
import os
import pathlib
import subprocess
import sys

import pytest

SCRIPT = pathlib.Path(__file__).parents[1] / "scripts" / "gpu_learn.sh"
STUB = """#!/usr/bin/env bash
# the training CLI: runs until SIGTERM, then writes an unfinished summary; anything else is Python
if [ "$1" = "-m" ] && [ "$2" = "mjx_infopower.cli" ]; then
  while [ $# -gt 0 ]; do [ "$1" = "--logdir" ] && d=$2; shift; done
  mkdir -p "$d"
  trap 'echo "{\\"finished\\": false}" > "$d/summary.json"; exit 0' TERM
  sleep 300 & wait
  exit 0
fi
exec PYTHON "$@"
"""
RUNS = ("stubtask:a:none", "stubtask:b:none")


def _call(cwd, env, budget, *runs, stop=""):
  env = dict(env, STOP=stop)
  out = subprocess.run(["bash", str(SCRIPT), str(budget), *runs], cwd=cwd, env=env,
                       capture_output=True, text=True, timeout=180)
  assert out.returncode == 0, out.stderr
  return out.stdout


def _stub_env(tmp_path, python3: str) -> dict:
  """The script's environment with `python3` (its text) first on PATH, no prelude, PARALLEL."""
  bindir = tmp_path / "bin"
  bindir.mkdir()
  (bindir / "python3").write_text(python3)
  (bindir / "python3").chmod(0o755)
  return dict(os.environ, PATH=f"{bindir}:{os.environ['PATH']}", NO_PRELUDE="1", PARALLEL="1",
              POLL="1", OUT=str(tmp_path / "out"))


def _alive(name):
  try:
    pid = int(pathlib.Path(f"/tmp/learn_runner_{name}.pid").read_text())
    os.kill(pid, 0)
    return True
  except (OSError, ValueError):
    return False


@pytest.mark.skipif(sys.platform != "linux", reason="setsid and process groups")
def test_stop_ends_one_runner_and_leaves_the_other(tmp_path):
  env = _stub_env(tmp_path, STUB.replace("PYTHON", sys.executable))
  try:
    out = _call(tmp_path, env, 2, *RUNS)
    assert "started runner stubtask-a-none" in out and "started runner stubtask-b-none" in out, out
    assert "runners still running" in out, out
    assert _alive("stubtask-a-none") and _alive("stubtask-b-none")
    out = _call(tmp_path, env, 0, RUNS[1], stop=RUNS[0])
    assert "stopped runner stubtask-a-none" in out, out
    assert not _alive("stubtask-a-none") and _alive("stubtask-b-none")
    # the train process had the signal, so the run wrote its summary (resumable, not finished)
    summary = tmp_path / "runs" / "learn" / "stubtask-a-none" / "summary.json"
    assert json.loads(summary.read_text()) == {"finished": False}
    out = _call(tmp_path, env, 0, RUNS[1], stop=RUNS[0])    # a second STOP of it says so
    assert "no runner stubtask-a-none is running" in out, out
  finally:
    _call(tmp_path, env, 0, stop=" ".join(RUNS))
  assert not _alive("stubtask-a-none") and not _alive("stubtask-b-none")
  for f in pathlib.Path("/tmp").glob("learn_runner_stubtask-*"):   # the script's runner files
    f.unlink()


@pytest.mark.skipif(sys.platform != "linux", reason="setsid and process groups")
def test_no_runner_starts_where_python_cannot_import_mujoco(tmp_path):
  """A call without the prelude's PYTHONPATH on the GPU machine (NO_PRELUDE=1 in a fresh shell):
  the runner would die at `import mujoco`; the script says so and starts none."""
  env = _stub_env(tmp_path, "#!/usr/bin/env bash\necho 'ModuleNotFoundError: mujoco' >&2; exit 1\n")
  out = _call(tmp_path, env, 5, RUNS[0])
  assert "not starting runner stubtask-a-none: python3 cannot import mujoco" in out, out
  assert "runners finished" in out and not _alive("stubtask-a-none"), out
  assert not (tmp_path / "runs" / "learn" / "stubtask-a-none.log").exists()
