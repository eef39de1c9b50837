"""One progress display for everything long (runs, replay, reports, campaigns, set-up).

On a terminal: a ``tqdm`` bar with the figures that matter (rate, ETA, counters). Not on a
terminal (CI logs, pipes): plain lines, one every ``line_period_s`` of wall time and one at
the end, so nothing a user starts is silent for more than a few seconds and a log stays
readable. ``RVD_PROGRESS=0`` turns both off, ``RVD_PROGRESS=lines`` forces lines.
"""
from __future__ import annotations

import os
import sys
import time
from typing import TextIO

LINE_PERIOD_S = 2.0


def mode(stream: TextIO | None = None) -> str:
    """``bar``, ``lines`` or ``off``: what :class:`Progress` shows on ``stream``."""
    env = os.environ.get("RVD_PROGRESS", "").strip().lower()
    if env in ("0", "off", "no", "false"):
        return "off"
    if env == "lines":
        return "lines"
    stream = stream or sys.stderr
    try:
        return "bar" if stream.isatty() else "lines"
    except (AttributeError, ValueError):
        return "lines"


class Progress:
    """``total`` units of work named ``desc``; :meth:`update` or :meth:`set` as it goes, :meth:`close` at the end.

    ``fmt`` turns a count into the text shown (e.g. simulated seconds); ``info`` (a dict, kept
    by :meth:`update`/:meth:`set`) is shown beside it: counters such as refusals or failures.
    ``total`` None: the amount is not known in advance (no percentage, no ETA).
    """

    def __init__(self, total: float | None, desc: str, unit: str = "", *, stream: TextIO | None = None,
                 line_period_s: float = LINE_PERIOD_S, fmt=None, show: str | None = None):
        self.total, self.desc, self.unit = total, desc, unit
        self.stream = stream or sys.stderr
        self.mode = show or mode(self.stream)
        self.n = 0.0
        self.info: dict = {}
        self._fmt = fmt or (lambda v: f"{v:g}")
        self._t0 = time.monotonic()
        self._next_line = self._t0 + line_period_s
        self._period = line_period_s
        self._bar = None
        self._closed = False
        if self.mode == "bar":
            from tqdm import tqdm
            self._bar = tqdm(total=total, desc=desc, unit=unit or "it", file=self.stream, dynamic_ncols=True,
                             leave=True, mininterval=0.2)

    def update(self, n: float = 1, **info) -> None:
        self.set(self.n + n, **info)

    def set(self, value: float, **info) -> None:
        if self._closed:
            return
        self.info.update(info)
        if self._bar is not None:
            self._bar.update(value - self.n)
            if info:
                self._bar.set_postfix({k: v for k, v in self.info.items()}, refresh=False)
        self.n = value
        if self.mode == "lines" and time.monotonic() >= self._next_line:
            self._next_line = time.monotonic() + self._period
            self._line()

    def _line(self, final: bool = False) -> None:
        wall = time.monotonic() - self._t0
        unit = f" {self.unit}" if self.unit else ""
        extra = "".join(f", {k} {v}" for k, v in self.info.items())
        if self.total is None:
            amount, eta = f"{self._fmt(self.n)}{unit}", ""
        else:
            frac = self.n / self.total if self.total else 1.0
            rate = self.n / wall if wall > 0 else 0.0
            left = (self.total - self.n) / rate if rate > 0 and not final else 0.0
            amount, eta = (f"{self._fmt(self.n)} / {self._fmt(self.total)}{unit} ({100 * frac:.0f} %)",
                           f", ETA {left:.0f} s")
        tail = f"done in {wall:.1f} s" if final else f"{wall:.0f} s{eta}"
        print(f"[{self.desc}] {amount}{extra}; {tail}", file=self.stream, flush=True)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        elif self.mode == "lines" and time.monotonic() - self._t0 >= self._period:
            self._line(final=True)          # a short task stays quiet: only long ones report an end

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
