"""`mjx-infopower` command line: `render`, `train`, `sweep`, `eval`, `export`, `plot`.

Each subcommand's arguments are defined next to the code it runs (envs/preview.py, train/cli.py);
this file only dispatches, so there is one source of truth per flag.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys

# subcommand -> module providing add_arguments(parser) and main(args)
_COMMANDS = {
    "render": ("mjx_infopower.envs.preview", "write a video and a PNG grid of what the agent sees"),
    "train": ("mjx_infopower.train.cli", "train agents (seeds vmapped in one program)"),
    "sweep": ("mjx_infopower.train.sweeps", "run one of the paper's experiments as a sweep"),
    "eval": ("mjx_infopower.train.eval_cli", "evaluate a run's checkpoint, under its own or other distractors"),
    "export": ("mjx_infopower.train.export", "write a checkpoint's policy alone (params, keys) for eval elsewhere"),
    "plot": ("mjx_infopower.train.plot_cli", "learning curves and a summary of runs, side by side"),
}
# subcommands that compile nothing: no compilation-cache flags
_NO_COMPILE = {"plot"}


def add_compile_cache_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--compile-cache", metavar="DIR", default=None,
                      help="JAX's persistent compilation cache: a second run of the same programs "
                      "loads them instead of compiling (the debug preset 67 -> 42 s on a 2-core CPU; "
                      "results bit-identical). Default $JAX_COMPILATION_CACHE_DIR, else "
                      "$XDG_CACHE_HOME/mjx_infopower/jax (~/.cache/...), pruned above 4 GiB; a "
                      "directory you name is not pruned")
  parser.add_argument("--no-compile-cache", action="store_true", help="compile everything afresh")


# Our default cache is pruned (least recently used first) above this size, where the `filelock`
# package JAX's pruning needs is installed (`--preset cpu-demo` writes ~5 MB; 207 MB while the
# distractor videos were constants of its programs).
DEFAULT_CACHE_MAX_BYTES = 4 * 1024**3


def compile_cache_dir(flag: str | None, disabled: bool, environ=os.environ) -> tuple[str | None, bool]:
  """(directory, is_default) of the persistent compilation cache, directory None for none:
  --no-compile-cache, then --compile-cache, then $JAX_COMPILATION_CACHE_DIR (JAX's own
  variable), then our default under the user's cache directory."""
  if disabled:
    return None, False
  if flag:
    return os.path.abspath(os.path.expanduser(flag)), False
  if environ.get("JAX_COMPILATION_CACHE_DIR"):
    return environ["JAX_COMPILATION_CACHE_DIR"], False
  base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
  return os.path.join(base, "mjx_infopower", "jax"), True


def configure_compile_cache(args: argparse.Namespace) -> str | None:
  """Points JAX's persistent compilation cache at `compile_cache_dir(...)` (before any compile);
  returns the directory, None when disabled. Only our default directory gets a size limit: JAX's
  pruning expects every entry to have been written with it on, which a directory of the user's
  need not be."""
  import jax
  path, is_default = compile_cache_dir(getattr(args, "compile_cache", None),
                                       getattr(args, "no_compile_cache", False))
  if path is None:
    jax.config.update("jax_enable_compilation_cache", False)
    return None
  os.makedirs(path, exist_ok=True)
  jax.config.update("jax_compilation_cache_dir", path)
  if is_default and importlib.util.find_spec("filelock") is not None:
    jax.config.update("jax_compilation_cache_max_size", DEFAULT_CACHE_MAX_BYTES)
  return path


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(prog="mjx-infopower", description=__doc__.splitlines()[0])
  sub = parser.add_subparsers(dest="command", required=True)
  for name, (module, help_text) in _COMMANDS.items():
    p = sub.add_parser(name, help=help_text)
    p.set_defaults(_module=module)
    if name not in _NO_COMPILE:
      add_compile_cache_arguments(p)
    try:
      importlib.import_module(module).add_arguments(p)
    except ModuleNotFoundError as e:  # a part not yet installed: say which
      p.set_defaults(_missing=str(e))
  args = parser.parse_args(argv)
  if getattr(args, "_missing", None):
    parser.error(f"subcommand {args.command!r} is unavailable: {args._missing}")
  if args.command not in _NO_COMPILE:
    try:
      cache = configure_compile_cache(args)
    except OSError as e:
      parser.error(f"cannot use the compilation cache directory: {e} (--compile-cache DIR, or "
                   "--no-compile-cache)")
    # stderr: stdout stays the subcommand's own (--print-config prints bare JSON)
    print(f"[{args.command}] compile cache: {cache or 'off'}", file=sys.stderr)
  return int(importlib.import_module(args._module).main(args) or 0)


if __name__ == "__main__":
  sys.exit(main())
