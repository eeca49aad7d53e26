"""The scripts' result files are never overwritten silently: `--overwrite` or another path.

Each script adds the flag with `add_overwrite_flag(parser)` and, right after parsing, calls
`check_new(parser, args, *paths)`, which exits with a usage error naming the first output that
already exists. A script that rewrites its file after every row (so a run cut by a time limit
keeps what it measured) checks once, before the first write. Subcommands that report their own
errors (`render`, `eval`) call `refuse_existing(overwrite, *paths)`, which raises FileExistsError.
"""

from __future__ import annotations

import argparse
import os


def add_overwrite_flag(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--overwrite", action="store_true", help="replace output files that already exist")


def existing(overwrite: bool, *paths: str | None) -> str | None:
  """The error for the first of `paths` that exists (None if none does, or with `overwrite`)."""
  if overwrite:
    return None
  for path in paths:
    if path and os.path.exists(path):
      return (f"{path} already exists; pass --overwrite to replace it, or choose another path "
              "(nothing was written)")
  return None


def refuse_existing(overwrite: bool, *paths: str | None) -> None:
  """FileExistsError with `existing`'s message (for commands that report errors themselves)."""
  msg = existing(overwrite, *paths)
  if msg:
    raise FileExistsError(msg)


def check_new(parser: argparse.ArgumentParser, args: argparse.Namespace, *paths: str | None) -> None:
  msg = existing(getattr(args, "overwrite", False), *paths)
  if msg:
    parser.error(msg)
