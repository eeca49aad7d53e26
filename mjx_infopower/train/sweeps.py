"""`mjx-infopower sweep <name>`: the paper's experiments as lists of runs, each one program over seeds.

Every run is `loop.run` of a TrainConfig with `seeds` seeds vmapped (and sharded) in one program;
where only a traced value differs between rows (the distractor level of Table 1) the rows are
vmapped together as well, through `per_seed` (seeds x levels in one program). Variants with
different networks have different shapes, so they are separate programs run one after another.
Afterwards the sweep writes a paper-style markdown table (`table.md`, plots.table) and a learning-
curve PNG (`curves.png`) in `<logdir>/`.

Sweeps: main (Fig. 5), levels (Table 1), grayscale (Table 2, grayscale videos), shifted-agent
(Table 3), clean (Table 5, no distractors), ablations (Table 6). `--scale 0.01` shrinks every
run's env steps, its eval interval and the table's columns by that factor; `--preset debug` swaps
the base config for a tiny one, so `mjx-infopower sweep levels --preset debug --dry-run` shows
what would run. The train command's config flags (`--video-dir`, `--agent`, `--eval-episodes`, ...)
apply to every run, except the fields the sweep sets itself (SWEEP_FIELDS). Bold marks the best
mean within each task (each level in `levels`), as the paper's tables do; `table.md` ends with a
note of what differs from the paper's table (baselines that are other methods, videos).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

from mjx_infopower.agents import config as agents_config
from mjx_infopower.train import cli
from mjx_infopower.train import config as config_lib
from mjx_infopower.train import plots

# Fig. 5's eight tasks, in the order the appendix lists them (its TIA parameters, "Training and
# Network details").
FIG5_TASKS = ("walker-walk", "cheetah-run", "finger-spin", "quadruped-walk", "hopper-stand",
              "ball_in_cup-catch", "cartpole-balance_sparse", "quadruped-run")
BASELINES = ("dreamer", "c-dreamer", "infopower-nwj")


@dataclasses.dataclass(frozen=True)
class Sweep:
  rows: tuple                 # tuple of (label, overrides dict), in the table's order
  columns: tuple              # (header prefix, metric key, env steps at scale 1)
  row_header: tuple = ("Name",)
  per_seed_level: bool = False   # rows differ only in level: vmap them together
  steps_fraction: float = 1.0    # env steps = the preset's (1M) x this x --scale
  bold_within: int | None = None  # bold the best per group of rows equal in this label part
  note: str = ""                 # printed under the table: what differs from the paper's


def _rew_sim(steps=(500_000, 1_000_000), sim=True):
  cols = [("Rew", "eval/return", s) for s in steps]
  if sim:
    cols += [("Sim", "sim", s) for s in steps]
  return tuple(cols)


def _bound(variant: str) -> str:
  b = agents_config.VARIANTS[variant].obs_bound
  return {"none": "None", "ba": "BA"}.get(b, b.upper())


_STD_NOTE = "Cells: mean ± standard deviation over seeds (numpy's, ddof 0), at the eval nearest each column."
SWEEPS: dict[str, Sweep] = {
    "main": Sweep(rows=tuple(((t, v), dict(task=t, variant=v, distractor="natural"))
                             for t in FIG5_TASKS for v in BASELINES),
                  columns=_rew_sim((100_000, 500_000, 1_000_000), sim=False), row_header=("Task", "Name"),
                  bold_within=0,
                  note="Fig. 5 draws curves; curves.png has them. The paper's TIA, DBC and DeepMDP "
                       "baselines are other methods and have no variant here."),
    "levels": Sweep(rows=tuple(((v, f"L{lv}"), dict(task="walker-stand", variant=v, distractor="natural", level=lv))
                               for lv in (1, 2, 3) for v in BASELINES),
                    columns=_rew_sim(), row_header=("Name", "Levels"), per_seed_level=True, bold_within=1,
                    note="Table 1's DBC and DeepMDP rows are other methods and have no variant here. "
                         "In the paper Table 6's Dreamer, C-Dreamer and InfoPower-NWJ rows repeat the "
                         "L3 rows (the same runs); `sweep ablations` runs them again on its own seeds."),
    "grayscale": Sweep(rows=tuple(((t,), dict(task=t, variant="infopower-nwj", distractor="natural",
                                              grayscale=True, agent_fraction=0.0))
                                  for t in ("walker-run", "cheetah-run", "hopper-stand", "ball_in_cup-catch",
                                            "walker-walk", "finger-spin", "hopper-hop")),
                       columns=_rew_sim((500_000, 800_000), sim=False), row_header=("Task",),
                       steps_fraction=0.8, bold_within=0,      # one row per task: nothing to bold
                       note="Table 2's videos are Kinetics 'driving car' clips in grey, without agent "
                            "videos: pass them with --video-dir (without it, the procedural videos in "
                            "grey). Its TIA and DBC columns are copied from those papers."),
    "shifted-agent": Sweep(rows=tuple(((t, v), dict(task=t, variant=v, distractor="shifted-agent"))
                                      for t in ("walker-walk", "cheetah-run") for v in ("c-dreamer", "infopower-nwj")),
                           columns=_rew_sim(sim=False), row_header=("Task", "Name"), bold_within=0,
                           note="Table 3's DBC and TIA rows are other methods and have no variant here."),
    "clean": Sweep(rows=tuple(((t, v), dict(task=t, variant=v, distractor="none"))
                              for t in FIG5_TASKS for v in ("dreamer", "infopower-nwj")),
                   columns=_rew_sim(sim=False), row_header=("Task", "Name"), bold_within=0),
    "ablations": Sweep(rows=tuple(((v, _bound(v)), dict(task="walker-stand", variant=v, distractor="natural"))
                                  for v in ("dreamer", "c-dreamer", "nongenerative-dreamer", "infopower-nce",
                                            "infopower-nwj", "inverse-only", "infopower-nwj-nopolicy")),
                       columns=_rew_sim(), row_header=("Name", "Obs bound"),
                       note="The infopower-nwj-nopolicy row is Fig. 7's '-Policy' ablation on this task, "
                            "not a row of Table 6."),
}
# What a sweep sets in each of its runs (not to be given as flags of `mjx-infopower sweep`).
SWEEP_FIELDS = ("task", "variant", "distractor", "level", "grayscale", "agent_fraction", "seeds",
                "per_seed", "env_steps")


def columns(name: str, scale: float) -> list[tuple[str, str, int]]:
  """The sweep's table columns (header, metric key, env steps) at `scale`."""
  out = []
  for prefix, key, steps in SWEEPS[name].columns:
    s = max(1, int(round(steps * scale)))
    out.append((f"{prefix}@{plots.steps_label(s)}", key, s))
  return out


def plan(name: str, seeds: int, scale: float, preset: str | None, overrides: dict) -> list[tuple]:
  """[(run_name, row labels, TrainConfig)] for sweep `name` (levels merged into one program).

  `overrides`: config fields for every run (not SWEEP_FIELDS). `--scale` multiplies env steps and,
  unless `overrides` sets it, `eval_every`, so that the scaled table columns have evaluations.
  """
  if name not in SWEEPS:
    raise ValueError(f"unknown sweep {name!r}; choose from {sorted(SWEEPS)}")
  if not scale > 0:
    raise ValueError(f"--scale must be > 0, got {scale}")
  clash = sorted(set(overrides) & set(SWEEP_FIELDS))
  if clash:
    raise ValueError(f"sweep {name!r} sets {clash} in its runs itself")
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
    kw["env_steps"] = max(1, int(round(base_cfg.env_steps * sw.steps_fraction * scale)))
    if "eval_every" not in overrides:
      kw["eval_every"] = max(1, int(round(base_cfg.eval_every * scale)))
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
        saved = config_lib.TrainConfig.with_defaults(json.load(f))
        finished = saved == cfg.json_dict()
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
  group = parser.add_argument_group("config fields for every run of the sweep (as for `train`)")
  cli.add_config_arguments(group, skip=SWEEP_FIELDS)


def overrides_from_args(args: argparse.Namespace) -> dict:
  """The config flags given (--video-dir, --agent, --eval-episodes, ...), without the sweep's own."""
  return {k: v for k, v in cli.overrides_from_args(args).items() if k not in SWEEP_FIELDS}


def main(args: argparse.Namespace) -> int:
  root = args.logdir or os.path.join("runs", f"sweep-{args.sweep}")
  try:
    runs = plan(args.sweep, args.seeds, args.scale, args.preset, overrides_from_args(args))
  except ValueError as e:
    print(f"mjx-infopower sweep: error: {e}", file=sys.stderr)
    return 2
  for run_name, labels, cfg in runs:
    print(f"{os.path.join(root, run_name)}: {cfg.task} {cfg.variant} distractor={cfg.distractor} "
          f"grayscale={cfg.grayscale} seeds={cfg.seeds} env_steps={cfg.env_steps:,} rows={labels}"
          + (f" per_seed={cfg.per_seed}" if cfg.per_seed else ""))
  if args.dry_run:
    return 0
  from mjx_infopower.train import loop  # heavy imports only when running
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
  import jax
  if jax.process_index() != 0:   # multi-host: the first process writes the sweep's table and plot
    return 0
  records = plots.load_records([os.path.join(root, n) for n, _, _ in runs])
  by_label = {}
  for (run_name, labels, cfg) in runs:
    recs = [r for r in records if r.get("_run", "") == run_name]
    for label in labels:
      if sw.per_seed_level:
        lv = int(label[-1][1:])
        by_label[label] = [r for r in recs if r.get("hp/level") == lv]
      else:
        by_label[label] = recs
  rows = [(label, by_label[label]) for label, _ in sw.rows]     # the paper's row order
  note = " ".join(x for x in (_STD_NOTE, sw.note) if x)
  table = plots.table(rows, columns(args.sweep, args.scale), out_md=os.path.join(root, "table.md"),
                      row_header=list(sw.row_header), bold_within=sw.bold_within, note=note)
  plots.learning_curves(records, os.path.join(root, "curves.png"),
                        group_by=("task", "variant", "distractor") + (("level",) if sw.per_seed_level else ()))
  print(table)
  return 0
