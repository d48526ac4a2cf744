"""Progress reporting for long stages: a rich bar on a terminal, a plain line every few seconds otherwise.

Always on stderr, so stdout stays clean for ``--json``.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

MAX_DECIMALS = 6  # a rate below a millionth per second reads as 0.000000


class Progress:
    """Counts work done towards ``total`` (in ``unit``) and shows the rate."""

    def __init__(self, description: str, total: float, unit: str, enabled: bool = True, done: float = 0.0):
        """``done``: work finished before this run (a resumed one), counted towards the total, not the rate."""
        self.description, self.total, self.unit, self.enabled = description, total, unit, enabled
        self.done = self._before = done
        self._start = time.monotonic()
        self._last_line = 0.0
        self._finished = False
        self._bar = None
        self._task = None

    def advance(self, amount: float, note: str = "") -> None:
        """Count ``amount`` more; ``note`` (e.g. the latest return) is shown beside the rate."""
        self.done += amount
        if not self.enabled:
            return
        rate = self.rate_text() + (f"  {note}" if note else "")
        if self._bar is not None:
            self._bar.update(self._task, completed=self.done, rate=rate)
        elif time.monotonic() - self._last_line > 5.0 or (self.done >= self.total and not self._finished):
            self._last_line = time.monotonic()
            self._finished = self.done >= self.total
            print(f"{self.description}: {self.done:,.0f}/{self.total:,.0f} {self.unit} ({rate})",
                  file=sys.stderr, flush=True)

    def rate(self) -> float:
        return (self.done - self._before) / max(time.monotonic() - self._start, 1e-9)

    def rate_text(self) -> str:
        """The rate as a person reads it: "2,048 steps/s", and below ten two significant digits ("1.5 sim-s/s",
        "0.16 epochs/s": a rounded "0 epochs/s" said nothing)."""
        rate = self.rate()
        if not math.isfinite(rate) or rate <= 0:  # a retried Ray task's progress taken back can dip it below 0
            return f"0 {self.unit}/s"
        rounded = float(f"{rate:.2g}")
        if rounded >= 10:
            return f"{rate:,.0f} {self.unit}/s"
        decimals = min(1 - math.floor(math.log10(rounded)), MAX_DECIMALS)  # never an exponent
        return f"{rounded:.{decimals}f} {self.unit}/s"

    @contextmanager
    def running(self) -> Iterator[Progress]:
        if self.enabled and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, Progress as RichProgress, TextColumn, TimeRemainingColumn

            with RichProgress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
                              TextColumn("{task.fields[rate]}"), TimeRemainingColumn(),
                              console=Console(stderr=True)) as bar:
                self._bar = bar
                self._task = bar.add_task(self.description, total=self.total, completed=self.done, rate="")
                yield self
            self._bar = None
        else:
            yield self
