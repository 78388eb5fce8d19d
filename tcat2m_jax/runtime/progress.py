"""A one-line progress bar with rate and ETA on stderr (no tqdm dependency).

Used by the training loop (`train/loop.py`) and the evaluation's repeats (`eval/run_eval.py`).
"""

from __future__ import annotations

import math
import sys
import time
from typing import IO


class Progress:
    """`[####----]  120/300  40%  3.1 steps/s  ETA 0:00:58  loss 0.123` on one stderr line."""

    def __init__(self, total: int, *, start: int = 0, stream: IO[str] | None = None,
                 width: int = 24, min_interval_s: float = 0.5):
        self.total, self.start, self.width = total, start, width
        self.stream = stream if stream is not None else sys.stderr
        self.min_interval_s = min_interval_s
        self._t0 = time.perf_counter()
        self._last = -math.inf
        self._tty = getattr(self.stream, "isatty", lambda: False)()
        if not self._tty:  # a log file: one line per update, so fewer of them
            self.min_interval_s = max(min_interval_s, 10.0)

    def restart_clock(self, step: int) -> None:
        """Measure the rate from here (call after the first, compiling, step)."""
        self.start, self._t0 = step, time.perf_counter()

    def update(self, step: int, text: str = "", *, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last < self.min_interval_s:
            return
        self._last = now
        done = max(0, step - self.start)
        rate = done / max(now - self._t0, 1e-9)
        left = max(0, self.total - step)
        eta = _hms(left / rate) if rate > 0 else "?"
        rate_text = f"{rate:.2f} steps/s" if done > 0 else "compiling"
        frac = step / max(self.total, 1)
        filled = int(round(self.width * min(frac, 1.0)))
        bar = "#" * filled + "-" * (self.width - filled)
        line = (f"[{bar}] {step:>{len(str(self.total))}}/{self.total} {100 * frac:3.0f}% "
                f"{rate_text} ETA {eta} {text}")
        self.stream.write(("\r" + line) if self._tty else (line + "\n"))
        self.stream.flush()

    def close(self) -> None:
        if self._tty:
            self.stream.write("\n")
            self.stream.flush()


def _hms(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"
