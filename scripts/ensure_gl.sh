#!/usr/bin/env bash
# Makes sure an OSMesa OpenGL library is present for mujoco.Renderer (the reference renderer in
# tests/test_render.py). Installs Debian's libosmesa6 when missing and we are root; otherwise says so.
set -u
if ldconfig -p 2>/dev/null | grep -q libOSMesa; then exit 0; fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "installing libosmesa6 for mujoco.Renderer (reference renderer in tests)"
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libosmesa6) >/dev/null 2>&1 \
    || echo "warning: could not install libosmesa6; GL reference tests will fail" >&2
else
  echo "warning: libOSMesa not found and not root; install libosmesa6 for the GL reference tests" >&2
fi
