"""How often a run's KL sat above its free nats: per window of env steps, the mean of the
iterations' `loss/kl` and the share of iterations whose mean KL is above the free nats (below
them the KL term gives neither the posterior nor the prior a gradient, bounds.kl_free_nats), next
to the run's last eval return. Runs logged since the forty-second session also carry
`loss/kl_above_free_nats` (the share of updates, not of iterations), printed when present.

  python scripts/kl_share.py docs/results/train_*_metrics.jsonl.gz [--free-nats 1] [--windows 0,20000,50000,101000]

A run's free nats are its variant's default (`agents.VARIANTS`: dreamer 3, the others 1) unless
--free-nats is given. docs/PERF_NOTES.md, forty-second session, has the table this printed for the GPU runs.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from mjx_infopower.agents import config as agent_config  # noqa: E402  (no jax at import)
from mjx_infopower.train import logs  # noqa: E402


def share(rows: list[dict], free_nats: float, windows: list[int]) -> list[tuple]:
  """[(lo, hi, mean KL, share of iterations above free_nats, mean of loss/kl_above_free_nats or
  None)] over the rows with `loss/kl` whose env_steps lie in [lo, hi); a window without such rows
  (NaN, NaN, None), so every window keeps its column."""
  train = [r for r in rows if r.get("loss/kl") is not None]
  out = []
  for lo, hi in zip(windows[:-1], windows[1:]):
    sel = [r for r in train if lo <= r["env_steps"] < hi]
    if not sel:
      out.append((lo, hi, float("nan"), float("nan"), None))
      continue
    kl = np.array([r["loss/kl"] for r in sel], np.float64)
    upd = [r["loss/kl_above_free_nats"] for r in sel if r.get("loss/kl_above_free_nats") is not None]
    out.append((lo, hi, float(kl.mean()), float((kl > free_nats).mean()),
                float(np.mean(upd)) if upd else None))
  return out


def last_eval(rows: list[dict]) -> tuple[int, float]:
  ev = [r for r in rows if r.get("eval/return") is not None]
  if not ev:
    return 0, float("nan")
  last = max(r["env_steps"] for r in ev)
  return last, float(np.mean([r["eval/return"] for r in ev if r["env_steps"] == last]))


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("metrics", nargs="+", help="metrics.jsonl(.gz) files of runs")
  p.add_argument("--free-nats", type=float, default=None)
  p.add_argument("--windows", default="0,20000,50000,101000")
  a = p.parse_args(argv)
  windows = [int(w) for w in a.windows.split(",")]
  print("| run | variant | last eval | " + " | ".join(
      f"{lo // 1000}-{hi // 1000}k: mean KL / share above" for lo, hi in zip(windows[:-1], windows[1:])) + " |")
  print("|---|---|---|" + "---|" * (len(windows) - 1))
  for path in a.metrics:
    try:
      rows = logs.read_metrics(path)
    except (OSError, ValueError) as e:
      p.error(str(e))
    variant = next((r["variant"] for r in rows if "variant" in r), "?")
    if a.free_nats is not None:
      free = a.free_nats
    elif variant in agent_config.VARIANTS:
      free = agent_config.VARIANTS[variant].free_nats
    else:
      p.error(f"{path}: variant {variant!r} is not one of {sorted(agent_config.VARIANTS)}; give --free-nats")
    step, ret = last_eval(rows)
    cells = [("-" if np.isnan(kl) else f"{kl:.3f} / {s:.2f}") + (f" ({u:.2f} of updates)" if u is not None else "")
             for _, _, kl, s, u in share(rows, free, windows)]
    print(f"| {path.split('/')[-1].replace('_metrics.jsonl.gz', '')} | {variant} | {ret:.0f} at "
          f"{step // 1000}k | " + " | ".join(cells) + " |")


if __name__ == "__main__":
  main()
