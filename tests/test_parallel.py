"""Worker processes: results in task order, and a failure that stops the rest instead of waiting them out."""

from __future__ import annotations

import time

import pytest

from s2s.core.parallel import ordered_results, run_tasks

SLOW_S = 30.0


def _square_later(task: int) -> int:
    time.sleep(0.3 if task == 0 else 0.0)  # the first finishes last
    return task * task


def _fail_first(task: int) -> int:
    if task == 0:
        raise ValueError("task 0 failed")
    time.sleep(SLOW_S)
    return task


def test_results_come_in_task_order_whatever_order_workers_finish_in() -> None:
    assert list(ordered_results(_square_later, [0, 1, 2, 3], workers=2)) == [0, 1, 4, 9]
    assert run_tasks(_square_later, [0, 1, 2, 3], workers=1) == [0, 1, 4, 9]


def test_a_failing_task_stops_the_others_instead_of_waiting_for_them() -> None:
    began = time.monotonic()
    with pytest.raises(ValueError, match="task 0 failed"):
        run_tasks(_fail_first, list(range(6)), workers=2)
    assert time.monotonic() - began < SLOW_S  # not the five slow tasks run out one after another
