"""One reproduce step in a process of its own (``--jobs N``): spawned for the step and gone with it, so its
memory is the kernel's again when it ends, in a process group of its own with the workers it starts.

Its outcome comes back on a pipe of its own. A process per step, not a pool of reused workers: a pool's
idle workers share one queue, and a worker killed while idle (or an executor thread that replaces a
worker while the pool shuts down) can leave the others waiting on it for ever — an interrupted run that
never exits.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import pickle
import signal
from multiprocessing.connection import Connection, wait
from typing import Any

from s2s.core.errors import S2SError


class StepProcess:
    """``fn(task)`` in a spawned process; :meth:`result` gives what it returned or raises what it raised,
    as a future's would."""

    def __init__(self, fn: Any, task: Any, label: str):
        context = mp.get_context("spawn")
        self.reader, writer = context.Pipe(duplex=False)
        self.label = label
        self.process = context.Process(target=_answer, args=(fn, task, writer), name=f"s2s step {label}")
        self.process.start()
        writer.close()  # the child holds the only writing end: the reader sees its end, answered or not
        self._outcome: tuple[bool, Any] | None = None

    @property
    def pid(self) -> int:
        return self.process.pid

    def collect(self) -> None:
        """Read the outcome (its process has answered or ended) and reap the process."""
        try:
            self._outcome = self.reader.recv()
        except EOFError:  # it ended without answering: killed, out of memory
            self._outcome = None
        self.reader.close()
        self.process.join(timeout=60)
        if self.process.is_alive():  # answered, then stuck on its way out: its work is done
            signal_step(self.pid, signal.SIGKILL)
            self.process.join()

    def result(self) -> Any:
        if self._outcome is None:
            raise S2SError(f"reproduce: the process of step {self.label} died (exit code {self.process.exitcode}: "
                           "killed, or out of memory); rerun the same command to resume")
        ok, value = self._outcome
        if not ok:
            raise value
        return value


def ready(processes: list[StepProcess], timeout_s: float | None = None) -> list[StepProcess]:
    """Those of ``processes`` that have answered or ended, waiting up to ``timeout_s`` (None: for ever) for
    the first."""
    readers = set(wait([p.reader for p in processes], timeout=timeout_s))
    return [p for p in processes if p.reader in readers]


def signal_step(pid: int, signum: int) -> None:
    """``signum`` to a step's process group (the step and its workers) — or, before the step has made its
    group, to the step's process alone."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        try:
            os.killpg(pid, signum)
        except ProcessLookupError:
            os.kill(pid, signum)


def _answer(fn: Any, task: Any, answer: Connection) -> None:
    try:
        outcome: tuple[bool, Any] = (True, fn(task))
    except BaseException as err:  # noqa: BLE001 — the parent decides what a failure means
        outcome = (False, _portable(err))
    answer.send(outcome)
    answer.close()


def _portable(err: BaseException) -> BaseException:
    """``err`` if it survives the trip to the parent, else an S2SError with its type and message."""
    try:
        pickle.loads(pickle.dumps(err))
    except Exception:  # noqa: BLE001 — any exception that does not pickle or unpickle
        return S2SError(f"{type(err).__name__}: {err}")
    return err
