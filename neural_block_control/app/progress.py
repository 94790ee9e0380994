"""A progress bar on stderr for long work (runs, bags, figures)."""
from __future__ import annotations

import sys
from typing import Any


class Progress:
    """One line redrawn on a terminal; otherwise a line at every quarter, so logs stay short.
    Called as progress(done, total)."""

    def __init__(self, label: str, unit: str = "steps", stream: Any = None) -> None:
        self.label, self.unit = label, unit
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = -1

    def __call__(self, done: int, total: int) -> None:
        percent = int(100 * done / max(total, 1))
        if self.tty:
            self.stream.write(f"\r{self.label} [{'#' * (percent // 4):<25}] {percent:3d}% "
                              f"({done}/{total} {self.unit})" + ("\n" if done >= total else ""))
        elif percent // 25 != self._last // 25 or (done >= total and self._last < 100):
            self.stream.write(f"{self.label}: {percent}% ({done}/{total} {self.unit})\n")
        self.stream.flush()
        self._last = percent
