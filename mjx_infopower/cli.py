"""`mjx-infopower` command line: `render`, `train`, `sweep`, `eval`.

Each subcommand's arguments are defined next to the code it runs (envs/preview.py, train/cli.py);
this file only dispatches, so there is one source of truth per flag.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand -> module providing add_arguments(parser) and main(args)
_COMMANDS = {
    "render": ("mjx_infopower.envs.preview", "write a video and a PNG grid of what the agent sees"),
    "train": ("mjx_infopower.train.cli", "train agents (seeds vmapped in one program)"),
    "sweep": ("mjx_infopower.train.sweeps", "run one of the paper's experiments as a sweep"),
    "eval": ("mjx_infopower.train.eval_cli", "evaluate a run's checkpoint, under its own or other distractors"),
}


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(prog="mjx-infopower", description=__doc__.splitlines()[0])
  sub = parser.add_subparsers(dest="command", required=True)
  for name, (module, help_text) in _COMMANDS.items():
    p = sub.add_parser(name, help=help_text)
    p.set_defaults(_module=module)
    try:
      importlib.import_module(module).add_arguments(p)
    except ModuleNotFoundError as e:  # a part not yet installed: say which
      p.set_defaults(_missing=str(e))
  args = parser.parse_args(argv)
  if getattr(args, "_missing", None):
    parser.error(f"subcommand {args.command!r} is unavailable: {args._missing}")
  return int(importlib.import_module(args._module).main(args) or 0)


if __name__ == "__main__":
  sys.exit(main())
