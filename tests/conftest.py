"""Shared test set-up: CPU only, OSMesa for mujoco.Renderer, LLVM -O0 and a compilation cache to keep
runs fast."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
# The CPU suite is compile-bound: LLVM at -O0 cut its compile-heavy tests by 10-35% on the 2-core
# CI-class machine (BENCHMARKS.md, "Set-up commands"). CPU runs only (a GPU pytest keeps -O3);
# the CLI subprocesses the tests start inherit it. Tests compare runs made under the same flags.
_flags = os.environ.get("XLA_FLAGS", "")
if os.environ["JAX_PLATFORMS"] == "cpu" and "xla_backend_optimization_level" not in _flags:
  os.environ["XLA_FLAGS"] = (_flags + " --xla_backend_optimization_level=0").strip()

import jax  # noqa: E402

# also in the environment: the CLI (mjx_infopower/cli.py), in this process or a subprocess, then
# resolves to the same cache instead of the user's ~/.cache/mjx_infopower
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".cache", "jax")))
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
