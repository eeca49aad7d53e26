"""scripts/<name>.py as a module, for the tests of a script's functions (loaded once per process)."""
import functools
import importlib.util
import pathlib
import sys


@functools.lru_cache(maxsize=None)
def load(name: str):
  path = pathlib.Path(__file__).parents[1] / "scripts" / f"{name}.py"
  spec = importlib.util.spec_from_file_location(name, path)
  module = importlib.util.module_from_spec(spec)
  sys.modules[spec.name] = module  # a script's dataclasses look themselves up there
  spec.loader.exec_module(module)
  return module
