"""Helpers for tests that watch other processes: wait for a condition, find who holds a file, and run a
watcher beside the code under test without losing its failure."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")
STARTUP_S = 300  # for workers to start writing: seconds on a quiet machine, minutes on a loaded one (Ray, torch)


def wait_for(condition: Callable[[], T], timeout_s: float) -> T:
    """The first truthy value ``condition()`` gives, polled until ``timeout_s`` (then the test fails)."""
    deadline = time.monotonic() + timeout_s
    while not (value := condition()):
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)
    return value


def typed_at_a_terminal() -> None:
    """``preexec_fn``: SIGINT as a command typed at a terminal has it (under a test run started in the
    background the command would inherit it ignored, and Ctrl-C rightly do nothing)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def started_in_the_background() -> None:
    """``preexec_fn``: SIGINT ignored, as a script's ``command &`` (or a CI runner) leaves it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def holder_of(path: Path) -> int | None:
    """The PID of a process (other than this one) with ``path`` open, or None."""
    target = str(path.resolve())
    for fd_dir in Path("/proc").glob("[0-9]*/fd"):
        pid = int(fd_dir.parent.name)
        if pid == os.getpid():
            continue
        try:
            fds = list(fd_dir.iterdir())
        except OSError:  # the process ended, or it is not ours to read
            continue
        for fd in fds:
            try:
                if os.readlink(fd) == target:
                    return pid
            except OSError:  # that descriptor closed meanwhile
                continue
    return None


class Beside:
    """``fn()`` in a thread beside the code under test; :meth:`join` re-raises whatever it raised."""

    def __init__(self, fn: Callable[[], None]):
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, args=(fn,), daemon=True)
        self.thread.start()

    def _run(self, fn: Callable[[], None]) -> None:
        try:
            fn()
        except BaseException as err:  # noqa: BLE001 — handed to the test's thread in join()
            self.error = err

    def join(self, timeout_s: float = 5.0) -> None:
        self.thread.join(timeout_s)
        if self.error is not None:
            raise self.error
