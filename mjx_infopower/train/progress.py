"""Console progress for the host loop: env steps, frames/s, updates/s, latest returns, ETA.

On a terminal the line is redrawn in place (carriage return); otherwise (CI, `| tee`, a log file)
it prints plain lines, at most one every `every_s` seconds, so logs stay readable. Rates are
measured between consecutive `update` calls and smoothed with an exponential moving average; the
first interval (which includes jit compilation) is not used for the ETA once a second one exists.
"""
from __future__ import annotations

import math
import sys
import time
from typing import Callable, Mapping, TextIO


def format_duration(seconds: float) -> str:
    """`3725` -> `1h02m05s`, `65` -> `1m05s`, `4.2` -> `4s`; `?` when unknown."""
    if seconds is None or not math.isfinite(seconds) or seconds < 0:
        return "?"
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    if h:
        return f"{h}h{m:02d}m{s:02d}s"
    if m:
        return f"{m}m{s:02d}s"
    return f"{s}s"


def _fmt_value(v) -> str:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return str(v)
    if math.isnan(v):
        return "-"          # not measured yet (the first line has no interval)
    if not math.isfinite(v):
        return str(v)
    return f"{v:.3g}" if abs(v) < 10 else f"{v:.1f}"


class Progress:
    """`Progress(total_env_steps)`, then `.update(env_steps, updates, {"eval/return": ...})`, `.close()`.

    `env_steps` and `updates` are cumulative counts (summed over seeds if you want aggregate
    throughput; the trainer decides and says so in `label`). `values`: latest scalars to show.
    """

    def __init__(self, total_env_steps: int, stream: TextIO | None = None, every_s: float | None = None,
                 label: str = "", clock: Callable[[], float] = time.monotonic, smoothing: float = 0.3):
        if total_env_steps <= 0:
            raise ValueError(f"total_env_steps must be > 0, got {total_env_steps}")
        self.total = int(total_env_steps)
        self.stream = stream if stream is not None else sys.stdout
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self.every_s = every_s if every_s is not None else (0.5 if self.tty else 10.0)
        self.label = label
        self.clock = clock
        self.smoothing = smoothing
        self._prev: tuple[float, int, int] | None = None  # (time, env_steps, updates)
        self._intervals = 0
        self.fps = float("nan")
        self.ups = float("nan")
        self._last_print = -math.inf
        self._width = 0
        self.values: dict = {}

    def _ema(self, old: float, new: float) -> float:
        if not math.isfinite(old) or self._intervals <= 2:  # 2nd replaces the compile-time 1st
            return new
        return (1 - self.smoothing) * old + self.smoothing * new

    def update(self, env_steps: int, updates: int = 0, values: Mapping | None = None,
               force: bool = False) -> str | None:
        """Records progress; prints (and returns) the line when due, else returns None."""
        now = self.clock()
        if self._prev is not None:
            t0, s0, u0 = self._prev
            dt = now - t0
            if dt > 0 and env_steps >= s0:
                self._intervals += 1
                self.fps = self._ema(self.fps, (env_steps - s0) / dt)
                self.ups = self._ema(self.ups, (updates - u0) / dt)
        self._prev = (now, int(env_steps), int(updates))
        if values:
            self.values.update({k: v for k, v in values.items() if v is not None})
        if not force and now - self._last_print < self.every_s:
            return None
        self._last_print = now
        line = self.line(env_steps)
        self._emit(line)
        return line

    def line(self, env_steps: int) -> str:
        """The progress text for `env_steps` with the current rates and values."""
        frac = min(1.0, env_steps / self.total)
        eta = (self.total - env_steps) / self.fps if self.fps and self.fps > 0 else float("nan")
        parts = [f"{self.label} " if self.label else "",
                 f"[{100 * frac:5.1f}%] env {env_steps:,}/{self.total:,}",
                 f" | {_fmt_value(self.fps)} fps | {_fmt_value(self.ups)} upd/s"]
        if self.values:
            parts.append(" | " + " ".join(f"{k} {_fmt_value(v)}" for k, v in self.values.items()))
        parts.append(f" | ETA {format_duration(eta)}")
        return "".join(parts)

    def _emit(self, line: str) -> None:
        if self.tty:
            pad = max(0, self._width - len(line))
            self.stream.write("\r" + line + " " * pad)
            self._width = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def print(self, text: str) -> None:
        """Prints a message without breaking the in-place line on a terminal."""
        if self.tty and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self._width = 0
        self.stream.write(text + "\n")
        self.stream.flush()

    def close(self, env_steps: int | None = None) -> None:
        """Prints the final line (if env_steps given) and ends the in-place line."""
        if env_steps is not None:
            self._emit(self.line(env_steps))
        if self.tty and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0
