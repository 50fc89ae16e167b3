"""A small progress line for long work (simulation, epochs, sweeps), written to stderr.

On a terminal it redraws one line; elsewhere (CI, log files) it prints a line at most every
`min_interval_s` seconds so logs stay short. No dependency beyond the standard library.
"""

from __future__ import annotations

import sys
import time


def _fmt_time(seconds: float) -> str:
    seconds = max(0.0, seconds)
    if seconds < 60:
        return f"{seconds:.0f}s"
    if seconds < 3600:
        return f"{seconds // 60:.0f}m{seconds % 60:02.0f}s"
    return f"{seconds // 3600:.0f}h{(seconds % 3600) // 60:02.0f}m"


class Progress:
    """`with Progress(total, "simulate") as p: p.update(n, extra="...")`.

    total: units of work (experiments, batches); update(n) adds n done units.
    """

    def __init__(self, total: int, label: str, unit: str = "", stream=None, min_interval_s: float = 5.0,
                 enabled: bool = True):
        self.total = max(int(total), 1)
        self.label = label
        self.unit = unit
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.min_interval_s = 0.2 if self.tty else min_interval_s
        self.done = 0
        self.t0 = time.perf_counter()
        self._last = 0.0

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def line(self, extra: str = "") -> str:
        elapsed = time.perf_counter() - self.t0
        frac = self.done / self.total
        width = 24
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        eta = elapsed / frac * (1 - frac) if frac > 0 else float("nan")
        eta_s = _fmt_time(eta) if frac > 0 else "?"
        text = f"{self.label} [{bar}] {self.done}/{self.total}{self.unit} {_fmt_time(elapsed)} eta {eta_s}"
        return f"{text} {extra}".rstrip()

    def update(self, n: int = 1, extra: str = "") -> None:
        self.done = min(self.done + n, self.total)
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < self.min_interval_s and self.done < self.total:
            return
        self._last = now
        if self.tty:
            self.stream.write("\r" + self.line(extra) + "\033[K")
        else:
            self.stream.write(self.line(extra) + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()
