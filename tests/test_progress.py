"""The progress line a user watches during a long stage."""

from __future__ import annotations

import pytest

from s2s.core import progress as progress_module
from s2s.core.progress import Progress


@pytest.mark.parametrize("done, seconds, text", [
    (40_960, 2.0, "20,480 steps/s"),
    (3, 2.0, "1.5 steps/s"),
    (1, 6.25, "0.16 steps/s"),  # slower than one per second: not a rounded "0 steps/s"
    (1, 40_000.0, "0.000025 steps/s"),  # never an exponent
    (99, 10.0, "9.9 steps/s"),
    (996, 100.0, "10 steps/s"),  # rounds up into the next decade: as the rates of ten and more read
    (999, 10_000.0, "0.10 steps/s"),
    (1, 1e300, "0.000000 steps/s"),
    (0, 1.0, "0 steps/s"),
])
def test_the_rate_reads_at_every_speed(monkeypatch, done, seconds, text) -> None:
    clock = iter([100.0, 100.0 + seconds])
    monkeypatch.setattr(progress_module.time, "monotonic", lambda: next(clock))
    progress = Progress("train", 100, "steps", enabled=False)
    progress.done = done
    assert progress.rate_text() == text
