"""One reproduce step in a process of its own (``--jobs N``): spawned for the step and gone with it, so its
memory is the kernel's again when it ends, in a process group of its own with the workers it starts.

Its outcome comes back on a pipe of its own. A process per step, not a pool of reused workers: a pool's
idle workers share one queue, and a worker killed while idle (or an executor thread that replaces a
worker while the pool shuts down) can leave the others waiting on it for ever — an interrupted run that
never exits.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
import pickle
import signal
import time
import traceback
from multiprocessing.connection import Connection, wait
from typing import Any

from s2s.core.errors import Interrupted, S2SError

POLL_S = 1.0  # how often a step's exit status is read while waiting for it


class StepTraceback(Exception):
    """The traceback of a step's failure, as its own process printed it (the cause of what it raised)."""


class StepProcess:
    """``fn(task)`` in a spawned process, once :meth:`start` ed; :meth:`result` gives what it returned or
    raises what it raised, as a future's would."""

    def __init__(self, fn: Any, task: Any, label: str):
        context = mp.get_context("spawn")
        self.reader, self._writer = context.Pipe(duplex=False)
        self.label = label
        self.process = context.Process(target=_answer, args=(fn, task, self._writer, label), name=f"s2s step {label}")
        self._outcome: tuple[bool, Any, str] | None = None

    def start(self) -> None:
        self.process.start()
        self._writer.close()  # the child holds the only writing end

    @property
    def read(self) -> bool:
        """Whether its outcome (or the lack of one) has been read."""
        return self.reader.closed

    def read_outcome(self) -> None:
        """Read what it answered, or that it ended without answering (killed, out of memory). Call once it
        is :func:`ready`; reading again does nothing."""
        if self.read:
            return
        try:
            if self.reader.poll(0):  # its answer, or EOF; nothing yet: it ended without one
                self._outcome = self.reader.recv()
        except (EOFError, OSError, pickle.UnpicklingError):  # cut off partway through its answer: none
            self._outcome = None
        finally:
            self.reader.close()

    def reap(self, timeout_s: float) -> None:
        """Wait for the process to end; one that has not after ``timeout_s`` (stuck on its way out, or
        interrupted and not yet stopped) is killed with its group. A step that ended without an answer has
        its group killed first: its workers would wait for it for ever (the kernel reuses no group id while
        a process of that group lives)."""
        if self.read and self._outcome is None:
            self.signal(signal.SIGKILL)
        self.process.join(timeout_s)
        if self.process.exitcode is None:
            self.signal(signal.SIGKILL)
            self.process.join()

    def signal(self, signum: int) -> None:
        """``signum`` to the step's process group (the step and its workers) — or, before the step has made
        its group, to the step's process alone (only while it has not been reaped: its PID is still its)."""
        if self.process.pid is None:  # never started
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):
            try:
                os.killpg(self.process.pid, signum)
            except ProcessLookupError:
                if self.process.exitcode is None:
                    os.kill(self.process.pid, signum)

    def result(self) -> Any:
        if self._outcome is None:
            code = self.process.exitcode
            how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
            raise S2SError(f"reproduce: the process of step {self.label} ended without an answer ({how}: killed, "
                           "out of memory, or it failed while starting — see its output); rerun to resume")
        ok, value, trace = self._outcome
        if not ok:
            raise value from StepTraceback(trace)
        return value


def ready(processes: list[StepProcess], timeout_s: float | None = None) -> list[StepProcess]:
    """Those of ``processes`` that have answered, ended, or been read already, waiting up to ``timeout_s``
    (None: for ever) for the first. Its pipe and its sentinel both stay open while a process the step
    forked lives on, so a step's end is also read from its exit status, every ``POLL_S``."""
    deadline = math.inf if timeout_s is None else time.monotonic() + timeout_s
    while True:
        done = [p for p in processes if p.read or p.process.exitcode is not None]
        if done:
            return done
        handles = {p.reader: p for p in processes} | {p.process.sentinel: p for p in processes}
        seen = wait(list(handles), timeout=max(0.0, min(POLL_S, deadline - time.monotonic())))
        if seen:
            return list(dict.fromkeys(handles[h] for h in seen))
        if time.monotonic() >= deadline:
            return []


def _answer(fn: Any, task: Any, answer: Connection, label: str) -> None:
    try:
        outcome: tuple[bool, Any, str] = (True, fn(task), "")
    except KeyboardInterrupt:  # this step stopped, as a PPO run or a collection says so themselves
        outcome = (False, Interrupted(f"step {label} was interrupted"), "")
    except BaseException as err:  # noqa: BLE001 — the parent decides what a failure means
        outcome = (False, _portable(err), "".join(traceback.format_exception(err)))
    answer.send(outcome)
    answer.close()


def _portable(err: BaseException) -> BaseException:
    """``err`` if it survives the trip to the parent, else a RuntimeError with its type and message (its
    traceback travels beside it)."""
    try:
        pickle.loads(pickle.dumps(err))
    except Exception:  # noqa: BLE001 — any exception that does not pickle or unpickle
        return RuntimeError(f"{type(err).__name__}: {err}")
    return err
