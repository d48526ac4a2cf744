"""Run independent tasks in worker processes (one simulator each), reporting progress as they go.

Results come back in task order whatever order the workers finish in, so a run is repeatable for the same
tasks. ``workers == 1`` runs in this process. With the ``ray`` executor every task is a Ray task instead
(:mod:`s2s.core.cluster`), on this machine or a cluster.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, TypeVar

from s2s.core.errors import ConfigError
from s2s.core.signals import STOP_SIGNALS

GRACE_S = 10.0  # how long interrupted workers get to finish their files
POLL_S = 0.2  # how often the parent passes the workers' progress on
LOCAL, RAY = "local", "ray"
EXECUTORS = (LOCAL, RAY)  # what runs a stage's workers or the study's steps: this machine, or Ray tasks
T = TypeVar("T")
R = TypeVar("R")

# Where report() sends progress: a queue to the parent inside a worker process, a callback in-process.
_progress_queue: Any = None
_local_report: Callable[[float], None] | None = None


# In a worker process: whether an interrupt has arrived (then it starts no further task), and whether a task
# is running. Only the first interrupt, and only in a task, raises: one that reached the pool's own loop would
# kill the worker (the pool would count as broken, and the parent would kill the others before they finished
# their files), and Ctrl-C brings two — the terminal's SIGINT, then the parent's SIGTERM — the second while
# the task finishes its file.
_stopping = False
_running = False


def _init_worker(q: Any) -> None:
    global _progress_queue
    _progress_queue = q
    # The parent passes interrupts on as SIGTERM; Ctrl-C also sends SIGINT, unless it is ignored (in jobs).
    for sig in STOP_SIGNALS:
        if sig == signal.SIGTERM or signal.getsignal(sig) is not signal.SIG_IGN:
            signal.signal(sig, _stop_worker)


def _stop_worker(_signum: int, _frame: object) -> None:
    global _stopping
    first, _stopping = not _stopping, True
    if _running and first:
        raise KeyboardInterrupt


def _unless_stopping(fn: Callable[[T], R], task: T) -> R:
    """``fn(task)`` in a worker process, unless an interrupt has already reached it: the pool hands a worker
    its next task while the last one unwinds, and that task would only be killed half-written."""
    global _running
    _running = True  # before the check: an interrupt between the two then raises
    try:
        if _stopping:
            raise KeyboardInterrupt
        return fn(task)
    finally:
        _running = False


def check_executor(executor: str, ray_address: str) -> None:
    """One line for an executor s2s does not know, or a Ray address without Ray."""
    if executor not in EXECUTORS:
        raise ConfigError(f"executor = {executor!r}: expected one of {', '.join(EXECUTORS)}")
    if ray_address and executor != RAY:
        raise ConfigError(f"ray_address = {ray_address!r} is used only with executor = ray")
    if executor == RAY:
        from s2s.core.cluster import require_ray  # Ray is an optional extra

        require_ray()


@contextmanager
def reporting_to(q: Any) -> Iterator[None]:
    """Within the block, :func:`report` puts what it is given on ``q`` (anything with ``put``)."""
    global _progress_queue
    previous, _progress_queue = _progress_queue, q
    try:
        yield
    finally:
        _progress_queue = previous


def report(amount: float) -> None:
    """Called from inside a task: add ``amount`` to the caller's progress."""
    if _progress_queue is not None:
        _progress_queue.put(amount)
    elif _local_report is not None:
        _local_report(amount)


def run_tasks(fn: Callable[[T], R], tasks: Sequence[T], workers: int,
              on_progress: Callable[[float], None] = lambda _: None, executor: str = LOCAL,
              ray_address: str = "") -> list[R]:
    """``[fn(task) for task in tasks]``, in ``workers`` processes (or as Ray tasks)."""
    return list(ordered_results(fn, tasks, workers, on_progress, executor, ray_address))


def ordered_results(fn: Callable[[T], R], tasks: Sequence[T], workers: int,
                    on_progress: Callable[[float], None] = lambda _: None, executor: str = LOCAL,
                    ray_address: str = "") -> Iterator[R]:
    """``fn(task)`` for each task, yielded in task order as soon as it and every task before it are done (so
    a caller can write each result away instead of holding them all). With ``executor == RAY`` each task is
    a Ray task on the cluster at ``ray_address`` (empty: a local instance), as many at once as it has CPUs."""
    global _local_report
    if executor == RAY:
        from s2s.core.cluster import ray_results  # Ray is an optional extra

        yield from ray_results(fn, tasks, ray_address, on_progress)
        return
    if workers <= 1 or len(tasks) <= 1:
        _local_report = on_progress
        try:
            for task in tasks:
                yield fn(task)
        finally:
            _local_report = None
        return
    context = mp.get_context("spawn")  # a fresh interpreter per worker: no inherited Bullet or torch state
    progress = context.Queue()

    def done_now(futures: list) -> set:
        done, _ = wait(futures, timeout=POLL_S, return_when=FIRST_COMPLETED)
        _drain(progress, on_progress)
        return done

    with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker,
                             initargs=(progress,)) as pool:
        pending = {pool.submit(_unless_stopping, fn, task): i for i, task in enumerate(tasks)}
        try:
            yield from in_task_order(pending, len(tasks), done_now, lambda future: future.result())
        except BaseException:  # an interrupt, a task that failed, or a caller that stopped reading (it failed)
            interrupt_children(pool, list(pending))
            raise
        _drain(progress, on_progress)


def in_task_order(pending: dict[Any, int], count: int, done_now: Callable[[list], Iterable[Any]],
                  result: Callable[[Any], R]) -> Iterator[R]:
    """The results of ``count`` tasks in task order, each as soon as it and every task before it are done.
    ``pending`` maps each running task's handle to its index and loses the handles as they finish;
    ``done_now(handles)`` waits a moment and returns those finished; ``result(handle)`` is its value (or
    raises the task's error, at once)."""
    finished: dict[int, R] = {}
    following = 0  # the next task to yield
    while pending or following < count:
        for handle in done_now(list(pending)):
            finished[pending.pop(handle)] = result(handle)
        while following in finished:
            yield finished.pop(following)
            following += 1


def _drain(q: Any, on_progress: Callable[[float], None]) -> None:
    while True:
        try:
            on_progress(q.get_nowait())
        except queue.Empty:
            return


def interrupt_children(pool: ProcessPoolExecutor, pending: list) -> None:
    """Pass an interrupt on to the workers (each finishes the file it is writing), give them ``GRACE_S`` to
    do so, then stop whatever still runs. A ``kill PID`` reaches only this process; Ctrl-C reaches all."""
    for child in mp.active_children():
        os.kill(child.pid, signal.SIGTERM)
    wait(pending, timeout=GRACE_S)
    pool.shutdown(wait=False, cancel_futures=True)
    for child in mp.active_children():
        child.kill()
