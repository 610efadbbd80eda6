"""The one-line progress of an experiment's rows: rows done, per-row and weighted overall
progress (weights from `swarmlab.repro.plan.row_cost`), elapsed time and ETA."""

from __future__ import annotations

import math
import sys
import time
from typing import Any

from swarm_batch.rows import Row, Settings
from swarmlab.repro.plan import row_cost

__all__ = ["ProgressBar"]

class ProgressBar:
    """One line: rows done, per-row and weighted overall progress, elapsed time and ETA."""

    def __init__(self, rows: list[Row], settings: Settings, stream: Any = None,
                 period: float = 30.0) -> None:
        self.rows = rows
        self.total = {r.key: settings.sequential_steps(r) for r in rows}
        self.weight = {r.key: row_cost(r, settings) for r in rows}
        self.done = dict.fromkeys(self.total, 0.0)
        self.finished: set[str] = set()
        # The stream of the call, not of the import (a test's captured stderr is closed later).
        self.stream = sys.stderr if stream is None else stream
        self.period = period
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.start = time.perf_counter()
        self._last = -math.inf

    def advance(self, key: str, steps: float, share: float = 1.0) -> None:
        """``steps`` more sequential steps of a task that holds ``share`` of the row's runs."""
        self.done[key] = min(self.total[key], self.done[key] + steps * share)
        self.show()

    def finish(self, key: str) -> None:
        self.done[key] = self.total[key]
        self.finished.add(key)
        self.show(force=True)

    def fraction(self) -> float:
        total = sum(self.weight.values())
        return sum(self.weight[k] * self.done[k] / max(self.total[k], 1)
                   for k in self.total) / max(total, 1e-12)

    def show(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last < (0.5 if self.tty else self.period):
            return
        self._last = now
        f = self.fraction()
        elapsed = now - self.start
        eta = elapsed * (1 - f) / f if f > 1e-6 else math.nan
        bar = "#" * int(30 * f) + "." * (30 - int(30 * f))
        running = [f"{k} {100 * self.done[k] / max(self.total[k], 1):.0f}%"
                   for k in self.total if k not in self.finished and self.done[k] > 0]
        line = (f"[{bar}] {100 * f:5.1f}%  rows {len(self.finished)}/{len(self.total)}  "
                f"{'  '.join(running)}  elapsed {_hms(elapsed)}  eta {_hms(eta)}")
        if self.tty:
            print("\r" + line[:160].ljust(160), end="", file=self.stream, flush=True)
        else:
            print(line, file=self.stream, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=self.stream)


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "--:--"
    s = int(s)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else \
        f"{s // 60}:{s % 60:02d}"
