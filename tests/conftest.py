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

jax.config.update("jax_compilation_cache_dir", os.path.join(os.path.dirname(__file__), "..", ".cache", "jax"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
