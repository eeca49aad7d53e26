"""Learning curves, paper-style tables and a console summary from run directories or records.

Inputs everywhere are "sources": a run directory (holding `metrics.jsonl` and `config.json`), a
sweep directory whose sub-directories are run directories, a metrics.jsonl path, a list of
record dicts, or a list mixing these. Records are grouped into variants by `group_by` keys (looked
up in the record, then in the run's config.json; default `variant`), and seeds are told apart by
(run directory, `seed`), so several run directories of one variant pool their seeds.
A record's per-seed hyperparameters (`hp/level`, `hp/c0`, ...) override the config's value of the
same field, so grouping by `level` tells apart the seeds of a run that vmapped several levels.
Spread is the standard deviation over seeds (numpy's default ddof=0; `spread="minmax"` for the
range); table cells are "mean ± std" over seeds, the paper's "± S.D. over 4 seeds" (it does not
say which ddof).
"""
from __future__ import annotations

import json
import math
import os
import re
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from mjx_infopower.train import logs

CONFIG_FILE = "config.json"
# Short names a table header may use ("Rew@500k"), as in the paper's tables.
ALIASES = {"Rew": "eval/return", "Sim": "sim", "Train": "train/return", "FPS": "fps"}


# ------------------------------------------------------------------------------ loading
def _load_dir(path: str) -> list[dict]:
    if os.path.isfile(os.path.join(path, logs.METRICS_FILE)):
        cfg = {}
        cfg_path = os.path.join(path, CONFIG_FILE)
        if os.path.isfile(cfg_path):
            with open(cfg_path, encoding="utf-8") as f:
                cfg = json.load(f)
        run = os.path.basename(os.path.normpath(path))
        return [_with_hp({**{k: v for k, v in cfg.items() if not isinstance(v, (dict, list))}, **r,
                          "_run": run}) for r in logs.read_metrics(path)]
    subdirs = sorted(d for d in os.listdir(path) if os.path.isdir(os.path.join(path, d)))
    found = [os.path.join(path, d) for d in subdirs if os.path.isfile(os.path.join(path, d, logs.METRICS_FILE))]
    if not found:
        raise FileNotFoundError(f"{path} holds no {logs.METRICS_FILE}, nor do its sub-directories")
    return [r for d in found for r in _load_dir(d)]


def _with_hp(record: dict) -> dict:
    """`hp/level: 2` in a record also sets `level` (a per-seed value wins over the config's)."""
    record.update({k[3:]: v for k, v in list(record.items()) if k.startswith("hp/")})
    return record


def load_records(sources: Any) -> list[dict]:
    """Flat list of records (copies) from run dirs, sweep dirs, metrics files or record dicts."""
    if isinstance(sources, (str, os.PathLike)) or isinstance(sources, dict):
        sources = [sources]
    out: list[dict] = []
    for src in sources:
        if isinstance(src, dict):
            out.append(_with_hp({"_run": "", **src}))
        elif isinstance(src, (str, os.PathLike)):
            src = os.fspath(src)
            if os.path.isdir(src):
                out.extend(_load_dir(src))
            elif os.path.isfile(src):
                run = os.path.basename(os.path.dirname(os.path.abspath(src)))
                out.extend(_with_hp({**r, "_run": run}) for r in logs.read_metrics(src))
            else:
                raise FileNotFoundError(f"no run directory or metrics file at {src}")
        else:
            raise TypeError(f"a source must be a path or a record dict, got {type(src).__name__}")
    return out


def group_label(record: dict, group_by: Sequence[str] = ("variant",)) -> str:
    """`variant` (or the joined `group_by` values), falling back to the run directory's name."""
    vals = [str(record[k]) for k in group_by if record.get(k) is not None]
    return " ".join(vals) if vals else (record.get("_run") or "run")


def group_records(sources: Any, group_by: Sequence[str] = ("variant",)) -> dict[str, list[dict]]:
    groups: dict[str, list[dict]] = {}
    for r in load_records(sources):
        groups.setdefault(group_label(r, group_by), []).append(r)
    return groups


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def per_seed_series(records: Iterable[dict], y: str, x: str = "env_steps") -> dict[tuple, dict[int, float]]:
    """(source, run, seed) -> {x: y} over records with a finite y (a later record at the same x
    wins). `_source` is set by callers that read several sources whose runs may share a name (two
    metrics files in one folder); records without it share one."""
    series: dict[tuple, dict[int, float]] = {}
    for r in records:
        if _finite(r.get(y)) and _finite(r.get(x)):
            key = (r.get("_source", ""), r.get("_run", ""), r.get("seed", 0))
            series.setdefault(key, {})[r[x]] = float(r[y])
    return series


# ------------------------------------------------------------------------------ curves
def curve(records: Iterable[dict], y: str, x: str = "env_steps", spread: str = "std") -> dict[str, np.ndarray]:
    """Mean and spread over seeds at every x some seed has: dict x, mean, lo, hi, n (seeds at x)."""
    if spread not in ("std", "minmax"):
        raise ValueError(f"spread must be 'std' or 'minmax', got {spread!r}")
    series = per_seed_series(records, y, x)
    xs = sorted({k for s in series.values() for k in s})
    out = {k: [] for k in ("x", "mean", "lo", "hi", "n")}
    for xv in xs:
        vals = np.array([s[xv] for s in series.values() if xv in s])
        mean = vals.mean()
        lo, hi = (mean - vals.std(), mean + vals.std()) if spread == "std" else (vals.min(), vals.max())
        for k, v in zip(out, (xv, mean, lo, hi, len(vals))):
            out[k].append(v)
    return {k: np.asarray(v) for k, v in out.items()}


def learning_curves(run_dirs_or_records: Any, out_png: str | None, x: str = "env_steps",
                    y: str | Sequence[str] = "eval/return", group_by: Sequence[str] = ("variant",),
                    spread: str = "std", title: str | None = None) -> dict[str, dict[str, dict]]:
    """One line per variant (mean over seeds) with a shaded spread; one panel per y key.

    Returns {y: {variant: curve dict}} (what was drawn); writes a PNG with matplotlib's Agg
    canvas (no global backend change) when out_png is given. Empty curves are left out.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ys = [y] if isinstance(y, str) else list(y)
    groups = group_records(run_dirs_or_records, group_by)
    drawn: dict[str, dict[str, dict]] = {}
    for key in ys:
        drawn[key] = {}
        for label, recs in groups.items():
            c = curve(recs, key, x, spread)
            if len(c["x"]):
                drawn[key][label] = c
    if not any(drawn.values()):
        raise ValueError(f"no finite values of {ys} against {x!r} in the given runs "
                         f"({sum(len(g) for g in groups.values())} records)")
    if out_png is not None:
        fig = Figure(figsize=(5.5 * len(ys), 4.0), dpi=100)
        FigureCanvasAgg(fig)
        what = "± std" if spread == "std" else "min-max"
        for i, key in enumerate(ys):
            ax = fig.add_subplot(1, len(ys), i + 1)
            for label, c in drawn[key].items():
                (line,) = ax.plot(c["x"], c["mean"], label=f"{label} (n={int(c['n'].max())})")
                ax.fill_between(c["x"], c["lo"], c["hi"], color=line.get_color(), alpha=0.2, linewidth=0)
            ax.set_xlabel(x)
            ax.set_ylabel(key)
            ax.set_title(title or f"{key}: mean {what} over seeds")
            ax.grid(alpha=0.3)
            if drawn[key]:
                ax.legend(fontsize=8)
        fig.tight_layout()
        os.makedirs(os.path.dirname(os.path.abspath(out_png)), exist_ok=True)
        fig.savefig(out_png)
    return drawn


# ------------------------------------------------------------------------------ tables
def parse_steps(text: str | int) -> int:
    """`500k` -> 500000, `1M` -> 1000000, `2.5M`, `100000` -> ints."""
    if isinstance(text, (int, np.integer)):
        return int(text)
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([kKmM]?)\s*", str(text))
    if not m:
        raise ValueError(f"cannot read env steps from {text!r} (use e.g. 500k, 1M, 100000)")
    return int(round(float(m.group(1)) * {"": 1, "k": 1e3, "m": 1e6}[m.group(2).lower()]))


def parse_column(col: str | tuple) -> tuple[str, str, int]:
    """`"Rew@500k"` -> ("Rew@500k", "eval/return", 500000); tuples (header, key, steps) pass."""
    if isinstance(col, tuple):
        if len(col) != 3:
            raise ValueError(f"a table column is (header, metric key, env steps), got {col!r}")
        header, key, steps = col
        return str(header), str(key), parse_steps(steps)
    if "@" not in col:
        raise ValueError(f"table column {col!r} must look like 'Rew@500k' or 'eval/return@1M'")
    key, steps = col.rsplit("@", 1)
    return col, ALIASES.get(key, key), parse_steps(steps)


def values_at(records: Iterable[dict], key: str, steps: int, tolerance: float = 0.05) -> list[tuple[int, float, float]]:
    """Per seed, (env steps, value, spacing) of `key` at the record nearest `steps` within
    tolerance * steps; spacing is the median gap between that seed's records (its eval interval),
    0 for a single record."""
    out = []
    for s in per_seed_series(records, key).values():
        near = [x for x in s if abs(x - steps) <= tolerance * steps]
        if near:
            x = min(near, key=lambda x: (abs(x - steps), x))
            gaps = np.diff(sorted(s))
            out.append((x, s[x], float(np.median(gaps)) if len(gaps) else 0.0))
    return out


def value_at(records: Iterable[dict], key: str, steps: int, tolerance: float = 0.05) -> list[float]:
    """Per seed, the value of `key` at the record nearest `steps` within tolerance * steps."""
    return [v for _, v, _ in values_at(records, key, steps, tolerance)]


def steps_label(steps: int) -> str:
    """500000 -> "500k", 1000000 -> "1M", 957000 -> "957k", 1500 -> "1.5k", 500 -> "500"."""
    if steps >= 1_000_000:
        return f"{steps / 1e6:.4g}M"
    return f"{steps / 1e3:.4g}k" if steps >= 1000 else str(steps)


def _fmt(mean: float, std: float, key: str) -> str:
    digits = 2 if abs(mean) < 10 or key == "sim" else 0
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def table(rows: Any, columns: Sequence[str | tuple], out_md: str | None = None,
          row_header: Sequence[str] | str = "Name", group_by: Sequence[str] = ("variant",),
          tolerance: float = 0.05, bold_best: bool = True, show_seeds: bool = True,
          bold_within: int | None = None, exact: float = 0.01, note: str = "") -> str:
    """A paper-style markdown table of mean ± std over seeds of metrics at given env steps.

    rows: {label: source} or [(label, source)] (label may be a tuple, one cell per row_header),
    or any source, grouped by `group_by`. columns: e.g. ["Rew@500k", "Rew@1M", "Sim@500k",
    "Sim@1M"] (Rew = eval/return, Sim = sim) or (header, key, env_steps) tuples. A seed counts at
    a step if it has a record within `tolerance` * steps of it (evals rarely land exactly on
    500k); "–" where no seed does. A cell whose records lie further from the column than
    `exact` * steps and the seed's eval interval (the median gap between its records) says where
    they are, "(at 957k)" (a run stopped short of 1M is not shown as 1M), and a
    cell from fewer seeds than the row has says "(n=3)". Bold marks the best mean per column
    (higher is better), over the whole table or, with `bold_within=i`, within each group of rows
    whose i-th label part is equal (per task, per level: as the paper bolds). `note` is printed
    under the table.
    """
    cols = [parse_column(c) for c in columns]
    if isinstance(rows, Mapping):
        pairs = list(rows.items())
    elif isinstance(rows, list) and rows and all(isinstance(r, tuple) and len(r) == 2 for r in rows):
        pairs = rows
    else:
        pairs = list(group_records(rows, group_by).items())
    headers = [row_header] if isinstance(row_header, str) else list(row_header)
    body = []
    for label, source in pairs:
        labels = list(label) if isinstance(label, tuple) else [label]
        if len(labels) != len(headers):
            raise ValueError(f"row label {label!r} has {len(labels)} parts but row_header has {len(headers)}")
        recs = load_records(source)
        cells, row_stats = [str(v) for v in labels], []
        for _, key, steps in cols:
            found = values_at(recs, key, steps, tolerance)
            vals = [v for _, v, _ in found]
            far = [x for x, _, gap in found if abs(x - steps) > max(exact * steps, gap)]
            far = max(far, key=lambda x: abs(x - steps)) if far else None
            row_stats.append((float(np.mean(vals)), float(np.std(vals)), len(vals), far) if vals else None)
        seeds = len(per_seed_series(recs, "env_steps"))
        group = labels[bold_within] if bold_within is not None else None
        body.append((cells, row_stats, seeds, group))
    best, group_size = {}, {}            # per (group, column): the best mean; per group: its rows
    for _, row_stats, _, group in body:
        group_size[group] = group_size.get(group, 0) + 1
        for j, st in enumerate(row_stats):
            if st is not None and ((group, j) not in best or st[0] > best[group, j]):
                best[group, j] = st[0]
    lines = ["| " + " | ".join(headers + [c[0] for c in cols] + (["Seeds"] if show_seeds else [])) + " |",
             "|" + "|".join([":--"] * len(headers) + ["--:"] * (len(cols) + int(show_seeds))) + "|"]
    for cells, row_stats, seeds, group in body:
        out = list(cells)
        for j, st in enumerate(row_stats):
            if st is None:
                out.append("–")
                continue
            text = _fmt(st[0], st[1], cols[j][1])
            if st[2] != seeds:
                text += f" (n={st[2]})"
            if st[3] is not None:
                text += f" (at {steps_label(st[3])})"
            out.append(f"**{text}**" if bold_best and group_size[group] > 1 and st[0] == best[group, j] else text)
        lines.append("| " + " | ".join(out + ([str(seeds)] if show_seeds else [])) + " |")
    if note:
        lines += ["", note]
    text = "\n".join(lines) + "\n"
    if out_md is not None:
        os.makedirs(os.path.dirname(os.path.abspath(out_md)), exist_ok=True)
        with open(out_md, "w", encoding="utf-8") as f:
            f.write(text)
    return text


# ------------------------------------------------------------------------------ summary
def _pm(mean: float, std: float) -> str:
    digits = 1 if abs(mean) >= 10 else 3
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def summary(records: Any, group_by: Sequence[str] = ("variant",)) -> str:
    """A console text block per variant: seeds, env steps reached, latest and best returns, sim."""
    groups = group_records(records, group_by)
    if not groups:
        return "no records\n"
    lines = []
    for label, recs in groups.items():
        steps = per_seed_series(recs, "env_steps")
        last_step = max((max(s) for s in steps.values()), default=0)
        lines.append(f"{label}: {len(steps)} seed(s), {last_step:,} env steps")
        for key in ("eval/return", "train/return", "sim", "fps"):
            series = per_seed_series(recs, key)
            if not series:
                continue
            latest = np.array([s[max(s)] for s in series.values()])
            at = max(max(s) for s in series.values())
            text = f"  {key:<13} latest {_pm(latest.mean(), latest.std())} (at {at:,})"
            if key.endswith("return"):
                best = np.array([max(s.values()) for s in series.values()])
                text += f", best {_pm(best.mean(), best.std())}"
            lines.append(text)
    return "\n".join(lines) + "\n"
