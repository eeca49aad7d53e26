"""`mjx-infopower plot`: learning curves and a summary of finished or running runs, side by side.

    mjx-infopower plot runs/a runs/b --out compare.png                 # one line per variant
    mjx-infopower plot runs/a runs/b --label plain --label stoch --out compare.png
    mjx-infopower plot runs/sweep --group-by variant level --y eval/return --y sim --at 100k --at 500k

A source is what `train.plots` reads: a run directory, a sweep directory of runs, or a
metrics.jsonl file (a run still training can be plotted: its file is read as far as it goes).
Seeds of sources that share a label are pooled. `--label` names each source's line instead,
which tells apart two runs of one variant (an option set with `--agent ...`). It prints a
summary per line (seeds, env steps reached, latest and best returns) and, with `--at`, a table
of mean ± std over seeds at those env steps; `--out` writes the PNG (one panel per `--y`). An
existing output is refused unless `--overwrite`. Nothing here compiles or needs a device.
"""

from __future__ import annotations

import argparse
import sys

from mjx_infopower import outputs
from mjx_infopower.train import plots


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("sources", nargs="+", metavar="SOURCE",
                      help="run directory, sweep directory or metrics.jsonl (several: one figure)")
  parser.add_argument("--out", default=None, help="PNG to write (default: print only)")
  parser.add_argument("--label", action="append", default=None, metavar="NAME",
                      help="name of each source's line, once per source in order (default: group by --group-by)")
  parser.add_argument("--group-by", nargs="+", default=["variant"], metavar="KEY",
                      help="record or config keys whose values name a line (default: variant)")
  parser.add_argument("--y", action="append", default=None, metavar="KEY",
                      help="metric to plot, one panel each (default: eval/return)")
  parser.add_argument("--spread", choices=("std", "minmax"), default="std",
                      help="shaded band: std over seeds (default) or their min-max range")
  parser.add_argument("--at", action="append", default=[], metavar="STEPS",
                      help="also print a table at these env steps (100k, 1M, ...): eval/return and sim")
  parser.add_argument("--overwrite", action="store_true", help="replace --out if it exists")


def _records(args) -> tuple[list[dict], tuple[str, ...]]:
  """The records of all sources and the keys that name their lines. Seeds are told apart by
  (run, seed), and two metrics files in one folder share a run name, so each record also
  carries its source's position (`_source`)."""
  if args.label is not None and len(args.label) != len(args.sources):
    raise ValueError(f"{len(args.label)} --label value(s) for {len(args.sources)} source(s): give "
                     "one per source, in order")
  recs = []
  for i, source in enumerate(args.sources):
    extra = {} if args.label is None else {"_label": args.label[i]}
    recs.extend({**r, "_source": i, **extra} for r in plots.load_records(source))
  return recs, (tuple(args.group_by) if args.label is None else ("_label",))


def main(args: argparse.Namespace) -> int:
  def fail(msg: str) -> int:
    print(f"mjx-infopower plot: error: {msg}", file=sys.stderr)
    return 2

  if args.out and not args.out.lower().endswith(".png"):
    return fail(f"--out {args.out}: the figure is a PNG, so the name must end in .png")
  if msg := outputs.existing(args.overwrite, args.out):
    return fail(msg)
  try:
    steps = [plots.parse_steps(s) for s in args.at]
    recs, group_by = _records(args)
    if not recs:
      return fail(f"no records in {' '.join(args.sources)} (metrics.jsonl is empty)")
    ys = args.y or ["eval/return"]
    plots.learning_curves(recs, args.out, y=ys, group_by=group_by, spread=args.spread)
  except (FileNotFoundError, ValueError) as e:
    return fail(str(e))
  print(plots.summary(recs, group_by), end="")
  if steps:
    cols = [(f"{h}@{plots.steps_label(s)}", key, s) for s in steps
            for h, key in (("Rew", "eval/return"), ("Sim", "sim"))]
    print()
    print(plots.table(recs, cols, group_by=group_by), end="")
  if args.out:
    print(f"wrote {args.out}")
  return 0
