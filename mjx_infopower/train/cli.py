"""`mjx-infopower train`: flags generated from `config.TrainConfig` (one source of truth).

Every dataclass field becomes `--field-name` (bools get `--x / --no-x`; dict fields take repeated
`KEY=VALUE`). Flags left out keep the preset's value, or the dataclass default (the paper's
setting) without `--preset`. Example:

  mjx-infopower train --task walker-walk --variant infopower-nwj --distractor natural --seeds 8 \\
      --env-steps 1000000 --logdir runs/x
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import typing

from mjx_infopower.train import checkpoint
from mjx_infopower.train import config as config_lib

_DICT_PARSERS = {
    # field -> (metavar, parser of the VALUE part)
    "agent": ("KEY=VALUE", lambda v: _json_or_str(v)),
    "per_seed": ("KEY=V1,V2,...", lambda v: [_json_or_str(x) for x in v.split(",")]),
}


def _json_or_str(v: str):
  try:
    return json.loads(v)
  except json.JSONDecodeError:
    return v


def parse_overrides(items, flag: str = "--set", parse=_json_or_str, metavar: str = "KEY=VALUE") -> dict:
  """["KEY=VALUE", ...] -> {KEY: parse(VALUE)} (VALUE as JSON where it parses, else the string);
  an item without "=" is refused, naming `flag`. Shared by this CLI and the scripts' --set."""
  out = {}
  for item in items:
    if "=" not in item:
      raise ValueError(f"{flag} expects {metavar}, got {item!r}")
    k, v = item.split("=", 1)
    out[k] = parse(v)
  return out


def _flag(name: str) -> str:
  return "--" + name.replace("_", "-")


def add_config_arguments(parser: argparse.ArgumentParser, skip: tuple[str, ...] = ()) -> None:
  """One flag per TrainConfig field, default None (= keep the preset's / dataclass's value)."""
  hints = typing.get_type_hints(config_lib.TrainConfig)
  defaults = config_lib.TrainConfig()
  for f in dataclasses.fields(config_lib.TrainConfig):
    if f.name in skip:
      continue
    tp = hints[f.name]
    help_text = f"{f.metadata.get('help', '')} (default {getattr(defaults, f.name)!r})"
    if tp is bool:
      parser.add_argument(_flag(f.name), action=argparse.BooleanOptionalAction, default=None, help=help_text)
    elif tp is dict:
      metavar, _ = _DICT_PARSERS[f.name]
      parser.add_argument(_flag(f.name), action="append", default=None, metavar=metavar, help=help_text)
    else:
      parser.add_argument(_flag(f.name), type=tp, default=None, help=help_text)


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--preset", choices=sorted(config_lib.PRESETS), default=None,
                      help="named config (paper, debug, cpu-demo, stream: see train/config.py); "
                      "flags given explicitly override it, --agent and --per-seed key by key")
  parser.add_argument("--logdir", required=True, help="run directory (refused if it exists, unless --resume)")
  parser.add_argument("--resume", action="store_true", help="continue the run in --logdir from its newest checkpoint")
  parser.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
  add_fast_compile_argument(parser)
  add_config_arguments(parser)


def add_fast_compile_argument(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--fast-compile", action=argparse.BooleanOptionalAction, default=None,
                      help="compile with LLVM at -O0 (XLA_FLAGS --xla_backend_optimization_level=0): "
                      "faster start-up, slower steps, float results that differ in the last bits "
                      "(resume with the same setting to continue exactly; default: on for the presets "
                      f"{sorted(FAST_COMPILE_PRESETS)}, unless XLA_FLAGS already sets the level)")


# Presets whose run time is nearly all compiling: the debug preset took 78.4 s at XLA's default
# -O3 and 53.7 s at -O0 on a 2-core AMD EPYC (BENCHMARKS.md, "Set-up commands").
FAST_COMPILE_PRESETS = frozenset({"debug"})
_OPT_FLAG = "--xla_backend_optimization_level"


def fast_compile_flags(xla_flags: str, preset: str | None, fast_compile: bool | None) -> str | None:
  """The XLA_FLAGS to run with, or None to leave them. An explicit level in `xla_flags` wins over
  the preset's default; `--fast-compile` with a conflicting explicit level is refused."""
  has_level = _OPT_FLAG in xla_flags
  if fast_compile is None:
    if preset not in FAST_COMPILE_PRESETS or has_level:
      return None
  elif not fast_compile:
    return None
  elif has_level:
    if f"{_OPT_FLAG}=0" in xla_flags.split():
      return None
    raise ValueError(f"--fast-compile asks for {_OPT_FLAG}=0 but XLA_FLAGS sets another level "
                     f"({xla_flags!r})")
  return (xla_flags + f" {_OPT_FLAG}=0").strip()


def overrides_from_args(args: argparse.Namespace) -> dict:
  """The config fields given on the command line, parsed."""
  out = {}
  for f in dataclasses.fields(config_lib.TrainConfig):
    value = getattr(args, f.name, None)
    if value is None:
      continue
    if f.name in _DICT_PARSERS:
      metavar, parse = _DICT_PARSERS[f.name]
      value = parse_overrides(value, _flag(f.name), parse, metavar)
    out[f.name] = value
  return out


def config_from_args(args: argparse.Namespace) -> config_lib.TrainConfig:
  """The preset with the flags given on top; with `--resume` and no `--preset`, the run's own
  `config.json` with the flags given on top (so `train --logdir X --resume` needs nothing else)."""
  saved = _saved_config(args) if getattr(args, "resume", False) and args.preset is None else None
  if saved is not None:
    return config_lib.load(None, **config_lib.merge(saved, overrides_from_args(args)))
  return config_lib.load(args.preset, **overrides_from_args(args))


def _saved_config(args: argparse.Namespace) -> dict | None:
  path = os.path.join(args.logdir, "config.json")
  if not os.path.exists(path):
    return None
  try:
    with open(path) as f:
      return config_lib.TrainConfig.with_defaults(dict(json.load(f)))
  except (OSError, ValueError, TypeError) as e:
    raise ValueError(f"--resume: {path} is unreadable ({e}); pass the run's flags (or --preset) "
                     "to resume without it") from e


def checkpointed_fast_compile(logdir: str) -> bool | None:
  """Whether the newest checkpoint under `logdir` was written at LLVM -O0 (None: no checkpoint,
  or it did not record its XLA_FLAGS), so that `--resume` continues bit for bit by default."""
  try:
    _, meta = checkpoint.latest(logdir)
  except checkpoint.CheckpointError:
    return None
  if meta.get("xla_flags") is None:
    return None
  return f"{_OPT_FLAG}=0" in str(meta["xla_flags"]).split()


def apply_fast_compile(args: argparse.Namespace) -> None:
  """Sets XLA_FLAGS for --fast-compile; must run before JAX starts its backends (it reads them then)."""
  flags = fast_compile_flags(os.environ.get("XLA_FLAGS", ""), args.preset, getattr(args, "fast_compile", None))
  if flags is None:
    return
  try:  # private API (jax 0.10): where it is missing, set the flags and trust the import order
    from jax._src import xla_bridge
    started = xla_bridge.backends_are_initialized()
  except (ImportError, AttributeError):
    started = False
  if started:
    raise ValueError("--fast-compile: JAX's backends already started, XLA_FLAGS can no longer change")
  os.environ["XLA_FLAGS"] = flags
  print(f"[train] fast compile: XLA_FLAGS={flags!r} (--no-fast-compile for XLA's default)", flush=True)


# What a bad config, logdir or checkpoint (or a full disk) raises: printed as one line with exit status 2 (train, sweep)
USER_ERRORS = (ValueError, MemoryError, FileExistsError, FileNotFoundError, checkpoint.CheckpointError,
               checkpoint.CheckpointWriteError)


def main(args: argparse.Namespace) -> int:
  from mjx_infopower.train import loop  # heavy imports only when running

  try:
    cfg = config_from_args(args)
    if args.print_config:
      print(cfg.to_json())
      return 0
    if args.resume and args.fast_compile is None and _OPT_FLAG not in os.environ.get("XLA_FLAGS", ""):
      args.fast_compile = checkpointed_fast_compile(args.logdir)   # as the checkpoint was written
    apply_fast_compile(args)
    loop.run(cfg, args.logdir, resume=args.resume)
  except USER_ERRORS as e:
    print(f"mjx-infopower train: error: {e}", file=sys.stderr)
    return 2
  return 0
