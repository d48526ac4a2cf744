"""Run independent tasks in worker processes (one simulator each), reporting progress as they go.

Results come back in task order whatever order the workers finish in, so a run is repeatable for the same
tasks. ``workers == 1`` runs in this process.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, TypeVar

from s2s.core.signals import terminate_as_interrupt

GRACE_S = 10.0  # how long interrupted workers get to finish their files
T = TypeVar("T")
R = TypeVar("R")

# Where report() sends progress: a queue to the parent inside a worker process, a callback in-process.
_progress_queue: Any = None
_local_report: Callable[[float], None] | None = None


def _init_worker(q: Any) -> None:
    global _progress_queue
    _progress_queue = q
    terminate_as_interrupt()  # the parent passes interrupts on as SIGTERM (SIGINT may be ignored in jobs)


def report(amount: float) -> None:
    """Called from inside a task: add ``amount`` to the caller's progress."""
    if _progress_queue is not None:
        _progress_queue.put(amount)
    elif _local_report is not None:
        _local_report(amount)


def run_tasks(fn: Callable[[T], R], tasks: Sequence[T], workers: int,
              on_progress: Callable[[float], None] = lambda _: None) -> list[R]:
    global _local_report
    if workers <= 1 or len(tasks) <= 1:
        _local_report = on_progress
        try:
            return [fn(task) for task in tasks]
        finally:
            _local_report = None
    context = mp.get_context("spawn")  # a fresh interpreter per worker: no inherited Bullet or torch state
    progress = context.Queue()
    results: dict[int, R] = {}
    with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker,
                             initargs=(progress,)) as pool:
        pending = {pool.submit(fn, task): i for i, task in enumerate(tasks)}
        try:
            while pending:
                done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(progress, on_progress)
                for future in done:
                    results[pending.pop(future)] = future.result()
        except KeyboardInterrupt:
            _interrupt_workers(pool, list(pending))
            raise
        _drain(progress, on_progress)
    return [results[i] for i in range(len(tasks))]


def _drain(q: Any, on_progress: Callable[[float], None]) -> None:
    while True:
        try:
            on_progress(q.get_nowait())
        except queue.Empty:
            return


def _interrupt_workers(pool: ProcessPoolExecutor, pending: list) -> None:
    """Pass an interrupt on to the workers (each finishes the file it is writing), give them ``GRACE_S`` to
    do so, then stop whatever still runs. A ``kill PID`` reaches only this process; Ctrl-C reaches all."""
    for child in mp.active_children():
        os.kill(child.pid, signal.SIGTERM)
    wait(pending, timeout=GRACE_S)
    pool.shutdown(wait=False, cancel_futures=True)
    for child in mp.active_children():
        child.kill()
