"""`mjx-infopower sweep <name>`: the paper's experiments as lists of runs, each one program over seeds.

Every run is `loop.run` of a TrainConfig with `seeds` seeds vmapped (and sharded) in one program;
where only a traced value differs between rows (the distractor level of Table 1) the rows are
vmapped together as well, through `per_seed` (seeds x levels in one program). Variants with
different networks have different shapes, so they are separate programs run one after another.
Afterwards the sweep writes a paper-style markdown table (`table.md`, plots.table) and a learning-
curve PNG (`curves.png`) in `<logdir>/`.

Sweeps: main (Fig. 5), levels (Table 1), grayscale (Table 2, grayscale videos), shifted-agent
(Table 3), clean (Table 5, no distractors), ablations (Table 6). `--scale 0.01` shrinks every
run's env steps (and the table's columns) by that factor; `--preset debug` swaps the base config
for a tiny one, so `mjx-infopower sweep levels --preset debug --dry-run` shows what would run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

from mjx_infopower.train import cli
from mjx_infopower.train import config as config_lib

FIG5_TASKS = ("walker-walk", "cheetah-run", "hopper-stand", "finger-spin", "cartpole-balance_sparse",
              "ball_in_cup-catch")
BASELINES = ("infopower-nwj", "dreamer", "c-dreamer")


@dataclasses.dataclass(frozen=True)
class Sweep:
  rows: tuple                 # tuple of (label, overrides dict)
  columns: tuple              # (header, metric key, env steps at scale 1)
  row_header: tuple = ("Name",)
  per_seed_level: bool = False   # rows differ only in level: vmap them together


def _rew_sim(steps=(500_000, 1_000_000), sim=True):
  cols = [(f"Rew@{s // 1000}k" if s < 1_000_000 else "Rew@1M", "eval/return", s) for s in steps]
  if sim:
    cols += [(f"Sim@{s // 1000}k" if s < 1_000_000 else "Sim@1M", "sim", s) for s in steps]
  return tuple(cols)


SWEEPS: dict[str, Sweep] = {
    "main": Sweep(rows=tuple(((t, v), dict(task=t, variant=v, distractor="natural"))
                             for t in FIG5_TASKS for v in BASELINES),
                  columns=_rew_sim((100_000, 500_000, 1_000_000), sim=False), row_header=("Task", "Name")),
    "levels": Sweep(rows=tuple(((v, f"L{lv}"), dict(task="walker-stand", variant=v, distractor="natural", level=lv))
                               for v in BASELINES + ("nongenerative-dreamer",) for lv in (1, 2, 3)),
                    columns=_rew_sim(), row_header=("Name", "Levels"), per_seed_level=True),
    "grayscale": Sweep(rows=tuple(((t,), dict(task=t, variant="infopower-nwj", distractor="natural", grayscale=True))
                                  for t in ("walker-run", "cheetah-run", "hopper-stand", "ball_in_cup-catch",
                                            "walker-walk", "finger-spin", "hopper-hop")),
                       columns=_rew_sim((500_000, 800_000), sim=False), row_header=("Task",)),
    "shifted-agent": Sweep(rows=tuple(((t, v), dict(task=t, variant=v, distractor="shifted-agent"))
                                      for t in ("walker-walk", "cheetah-run") for v in ("c-dreamer", "infopower-nwj")),
                           columns=_rew_sim(sim=False), row_header=("Task", "Name")),
    "clean": Sweep(rows=tuple(((t, v), dict(task=t, variant=v, distractor="none"))
                              for t in ("walker-walk", "cheetah-run", "finger-spin", "quadruped-walk",
                                        "hopper-stand", "ball_in_cup-catch", "cartpole-balance_sparse",
                                        "quadruped-run") for v in ("dreamer", "infopower-nwj")),
                   columns=_rew_sim(sim=False), row_header=("Task", "Name")),
    "ablations": Sweep(rows=tuple(((v,), dict(task="walker-stand", variant=v, distractor="natural"))
                                  for v in ("dreamer", "c-dreamer", "nongenerative-dreamer", "infopower-nce",
                                            "infopower-nwj", "inverse-only", "infopower-nwj-nopolicy")),
                       columns=_rew_sim(), row_header=("Name",)),
}


def plan(name: str, seeds: int, scale: float, preset: str | None, overrides: dict) -> list[tuple]:
  """[(run_name, row labels, TrainConfig)] for sweep `name` (levels merged into one program)."""
  if name not in SWEEPS:
    raise ValueError(f"unknown sweep {name!r}; choose from {sorted(SWEEPS)}")
  if not scale > 0:
    raise ValueError(f"--scale must be > 0, got {scale}")
  sw = SWEEPS[name]
  groups: dict = {}
  for label, row in sw.rows:
    key = tuple(sorted((k, v) for k, v in row.items() if not (sw.per_seed_level and k == "level")))
    groups.setdefault(key, []).append((label, row))
  runs = []
  for key, members in groups.items():
    base = dict(key)
    kw = {**base, **overrides, "seeds": seeds * len(members)}
    base_cfg = config_lib.load(preset, **{k: v for k, v in kw.items() if k != "seeds"})
    kw["env_steps"] = max(1, int(round(base_cfg.env_steps * scale)))
    if sw.per_seed_level:
      kw["per_seed"] = {"level": [row["level"] for _, row in members for _ in range(seeds)]}
    cfg = config_lib.load(preset, **kw)
    run_name = "_".join(str(v) for k, v in key if k in ("task", "variant", "distractor", "grayscale"))
    runs.append((run_name, [label for label, _ in members], cfg))
  return runs


def run_action(logdir: str, resume: bool, cfg: config_lib.TrainConfig | None = None) -> str:
  """What the sweep does with one run: "new" (no --resume: loop.run refuses an existing dir),
  "skip" (--resume, its summary.json says finished and its config.json is `cfg`), else "resume"
  if its dir exists (loop.run then continues it, or refuses a changed config naming the fields:
  a finished run swept again with other arguments is not silently left as it was)."""
  if not resume or not os.path.isdir(logdir):
    return "new"
  try:
    with open(os.path.join(logdir, "summary.json")) as f:
      finished = bool(json.load(f).get("finished"))
  except (OSError, ValueError):      # none yet (killed), or unreadable: the run rewrites it
    finished = False
  if finished and cfg is not None:
    try:
      with open(os.path.join(logdir, "config.json")) as f:
        finished = json.load(f) == json.loads(cfg.to_json())
    except (OSError, ValueError):
      finished = False
  return "skip" if finished else "resume"   # stopped early (Ctrl-C: finished false) or killed


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("sweep", choices=sorted(SWEEPS), help="which paper experiment")
  parser.add_argument("--logdir", default=None, help="root of the sweep's run dirs (default runs/sweep-<name>)")
  parser.add_argument("--seeds", type=int, default=4, help="seeds per row (paper: 4)")
  parser.add_argument("--scale", type=float, default=1.0, help="multiply every run's env steps (and table columns)")
  parser.add_argument("--preset", choices=sorted(config_lib.PRESETS), default=None, help="base config for every run")
  parser.add_argument("--dry-run", action="store_true", help="list the runs and exit")
  parser.add_argument("--resume", action="store_true", help="resume runs whose dirs exist; skip finished ones "
                      "(a stopped sweep exits 130 after checkpointing its current run)")
  cli.add_fast_compile_argument(parser)


def main(args: argparse.Namespace) -> int:
  root = args.logdir or os.path.join("runs", f"sweep-{args.sweep}")
  try:
    runs = plan(args.sweep, args.seeds, args.scale, args.preset, {})
  except ValueError as e:
    print(f"mjx-infopower sweep: error: {e}", file=sys.stderr)
    return 2
  for run_name, labels, cfg in runs:
    print(f"{os.path.join(root, run_name)}: {cfg.task} {cfg.variant} distractor={cfg.distractor} "
          f"grayscale={cfg.grayscale} seeds={cfg.seeds} env_steps={cfg.env_steps:,} rows={labels}"
          + (f" per_seed={cfg.per_seed}" if cfg.per_seed else ""))
  if args.dry_run:
    return 0
  from mjx_infopower.train import loop, plots  # heavy imports only when running
  try:
    cli.apply_fast_compile(args)
    for run_name, _, cfg in runs:
      logdir = os.path.join(root, run_name)
      action = run_action(logdir, args.resume, cfg)
      if action != "skip":
        summary = loop.run(cfg, logdir, resume=action == "resume")
        if not summary.get("finished"):   # Ctrl-C / SIGTERM: checkpointed; the later runs wait
          print(f"[sweep] stopped during {logdir} (checkpointed); `mjx-infopower sweep "
                f"{args.sweep} --resume` with the same arguments continues the sweep", flush=True)
          return 130
  except cli.USER_ERRORS as e:
    print(f"mjx-infopower sweep: error: {e}", file=sys.stderr)
    return 2
  sw = SWEEPS[args.sweep]
  records = plots.load_records([os.path.join(root, n) for n, _, _ in runs])
  rows = []
  for (run_name, labels, cfg) in runs:
    recs = [r for r in records if r.get("_run", "").endswith(run_name)]
    for j, label in enumerate(labels):
      if sw.per_seed_level:
        lv = int(label[-1][1:])
        sel = [r for r in recs if r.get("hp/level") == lv]
      else:
        sel = recs
      rows.append((label, sel))
  columns = [(h, k, max(1, int(round(s * args.scale)))) for h, k, s in sw.columns]
  table = plots.table(rows, columns, out_md=os.path.join(root, "table.md"), row_header=list(sw.row_header))
  plots.learning_curves(records, os.path.join(root, "curves.png"), group_by=("task", "variant", "distractor"))
  print(table)
  return 0
