"""Stopping a long run cleanly: SIGINT and SIGTERM as a request the run honours at its next safe point.

    with deferred_stop() as stop:
        for iteration in ...:
            ...                       # one unit of work, never cut in half
            if stop.requested:
                save_checkpoint(); break

A second signal while the first is pending raises ``KeyboardInterrupt`` at once (the user insists).
Outside the main thread (where Python cannot install handlers) the request is never set.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
R = TypeVar("R")


@dataclass
class StopRequest:
    signal_name: str = ""  # SIGINT or SIGTERM once one arrived

    @property
    def requested(self) -> bool:
        return bool(self.signal_name)


@contextlib.contextmanager
def deferred_stop() -> Iterator[StopRequest]:
    request = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield request
        return

    def handle(signum: int, _frame: object) -> None:
        if request.requested:
            raise KeyboardInterrupt
        request.signal_name = signal.Signals(signum).name

    previous = {sig: signal.signal(sig, handle) for sig in STOP_SIGNALS}
    try:
        yield request
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def terminate_as_interrupt() -> None:
    """Make SIGTERM raise ``KeyboardInterrupt`` like SIGINT does, so ``finally`` blocks run on ``kill PID``."""
    def handle(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handle)


@contextlib.contextmanager
def ignoring_interrupts() -> Iterator[None]:
    """SIGINT and SIGTERM ignored within the block (finishing a file a first interrupt asked to finish)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, signal.SIG_IGN) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def held_interrupts() -> Iterator[None]:
    """SIGINT and SIGTERM held back within the block (a commit and its cleanup are never cut in half), then
    delivered again to whatever handled them before, so the caller's own rules decide what they do."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    arrived: list[int] = []
    previous = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS
                if signal.getsignal(sig) is not None}  # one installed outside Python could not be put back
    closed = False

    def hold(signum: int, _frame: object) -> None:
        if not closed:
            arrived.append(signum)
            return
        # Still here after the block: a signal cut putting the handlers back short, between two of them. This
        # one, and every later one, goes where it belongs.
        try:
            _install({signum: previous[signum]})
        finally:
            _deliver(signum, previous[signum])

    try:
        _install(dict.fromkeys(previous, hold))
        yield
    finally:
        try:
            _install(previous)
        finally:
            closed = True  # only now: one arriving while they are put back is held with the rest, not twice
            for signum in dict.fromkeys(arrived):  # one delivery per kind: two Ctrl-C held read as one request
                _deliver(signum, previous[signum])


def cancellable_call(fn: Callable[[], R], before: Callable[[], None], after: Callable[[], None]) -> R:
    """``fn()``, which SIGINT interrupts (``KeyboardInterrupt``) however the process inherited SIGINT, between
    ``before()`` and ``after()``, which one SIGINT never cuts: a cancel during ``before()`` stops the call
    before ``fn`` starts; one during ``after()`` is too late to matter and dropped.

    A Ray worker learns of its task's cancel by SIGINT alone (``_thread.interrupt_main``, which does nothing
    where Python has no handler): a command started in the background by a non-interactive shell inherits
    SIGINT ignored, and so do the local Ray workers it starts, so a cancelled task ran on until killed."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is None:
        try:  # no handler can be installed here (or put back: one installed outside Python)
            before()
            return fn()
        finally:
            after()
    armed, arrived = [False], [False]

    def handle(_signum: int, _frame: object) -> None:
        if armed[0]:
            raise KeyboardInterrupt
        arrived[0] = True

    previous = signal.signal(signal.SIGINT, handle)
    try:
        before()
        if arrived[0]:
            raise KeyboardInterrupt
        armed[0] = True
        try:
            return fn()
        finally:
            armed[0] = False  # a cancel landing just before this store still ends the call, after() done
    finally:
        armed[0] = False
        try:
            after()
        finally:
            signal.signal(signal.SIGINT, previous)


def _install(handlers: dict[int, Any]) -> None:
    """Install each of ``handlers``. ``signal.signal`` first runs the handlers of signals that have arrived (in
    any thread), so one arriving after the first is in raises its ``KeyboardInterrupt`` from the next one's
    call, before that installs: the call is made again until it has, and the first such exception is raised
    once all are in. (Blocking the signals would not do: that holds them in this thread only. Between two
    calls the interpreter may run a handler too; :func:`held_interrupts`' holder mends what that leaves.)"""
    raised: BaseException | None = None
    for sig, handler in handlers.items():
        while signal.getsignal(sig) != handler:  # != : SIG_DFL given as 0 reads back as Handlers.SIG_DFL
            try:
                signal.signal(sig, handler)
            except BaseException as err:  # noqa: BLE001 — a handler's exception, raised again below
                raised = err if raised is None else raised
    if raised is not None:
        raise raised


def _deliver(signum: int, handler: object) -> None:
    """``signum`` to ``handler`` as if it arrived now. A Python handler is called, not reached through the
    kernel: a thread may block the signal (a Ray worker blocks SIGINT; its cancel arrives through
    ``_thread.interrupt_main``), and a raised one would stay pending for ever. An ignored one stays ignored."""
    if callable(handler):
        handler(signum, None)  # no frame: every handler here, and Python's default_int_handler, ignores it
    elif handler != signal.SIG_IGN:  # SIG_DFL, or None (a handler installed outside Python): the kernel's way
        signal.raise_signal(signum)


def settle() -> None:
    """From now on SIGINT and SIGTERM are ignored: the command's outcome is decided and its exit code must
    say so, not a late signal's."""
    if threading.current_thread() is threading.main_thread():
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)
