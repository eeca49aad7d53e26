"""The scripts' result files are never overwritten silently: `--overwrite` or another path.

Each script adds the flag with `add_overwrite_flag(parser)` and, right after parsing, calls
`check_new(parser, args, *paths)`, which exits with a usage error naming the first output that
already exists. A script that rewrites its file after every row (so a run cut by a time limit
keeps what it measured) checks once, before the first write.
"""

from __future__ import annotations

import argparse
import os


def add_overwrite_flag(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--overwrite", action="store_true", help="replace output files that already exist")


def check_new(parser: argparse.ArgumentParser, args: argparse.Namespace, *paths: str | None) -> None:
  if getattr(args, "overwrite", False):
    return
  for path in paths:
    if path and os.path.exists(path):
      parser.error(f"{path} already exists; pass --overwrite to replace it, or choose another path "
                   "(nothing was written)")
