"""A minimal progress bar on stderr (no dependency); silent when stderr is not a terminal
unless ``force=True``, so logs and CI output stay readable."""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """``with Progress(total, "training") as p: ... p.update(n)``."""

    def __init__(self, total: int, label: str, *, stream=None, force: bool = False,
                 width: int = 30):
        self.total, self.label, self.width = max(1, int(total)), label, width
        self.stream = stream or sys.stderr
        self.enabled = force or getattr(self.stream, "isatty", lambda: False)()
        self.done = 0
        self.t0 = time.monotonic()
        self._last = 0.0

    def update(self, n: int = 1, *, note: str = "") -> None:
        self.done = min(self.total, self.done + n)
        now = time.monotonic()
        if self.enabled and (now - self._last > 0.1 or self.done == self.total):
            self._last = now
            frac = self.done / self.total
            bar = "#" * int(frac * self.width)
            self.stream.write(f"\r{self.label:<18} [{bar:<{self.width}}] {100 * frac:5.1f}% "
                              f"{now - self.t0:6.1f}s {note[:30]:<30}")
            self.stream.flush()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
        elif exc[0] is None:
            self.stream.write(f"{self.label}: done in {time.monotonic() - self.t0:.1f} s\n")
