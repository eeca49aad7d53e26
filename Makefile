# Two set-up commands: `make run` and `make test`. Both install into .venv when needed.
PY ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= osmesa
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: install run test test-slow gl clean

$(STAMP): pyproject.toml
	test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q -U pip
	$(VPY) -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# OSMesa for mujoco.Renderer, the reference the renderer tests compare against.
gl:
	@bash scripts/ensure_gl.sh

run: install
	$(VENV)/bin/mjx-infopower train --preset cpu-demo --logdir runs/demo-$$(date +%Y%m%d-%H%M%S)

# The suite is compile-bound and XLA compiles on one thread: two pytest-xdist workers use both of
# CI's cores. Tests sharing a cached compile stay on one worker (--dist loadgroup, xdist_group).
TEST_WORKERS ?= 2
test: install gl
	$(VPY) -m pytest -q -x -n $(TEST_WORKERS) --dist loadgroup --durations=15 tests

test-slow: install gl
	$(VPY) -m pytest -q -m slow -n $(TEST_WORKERS) --dist loadgroup tests

clean:
	rm -rf $(VENV) build *.egg-info
