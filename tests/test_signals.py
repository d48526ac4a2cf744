"""Interrupts held back around a write, then handed on: what decides whether a stop is honoured at all."""

from __future__ import annotations

import _thread
import os
import signal
import threading
import time

import pytest

from s2s.core.signals import cancellable_call, held_interrupts


@pytest.fixture
def python_default_sigint():
    """SIGINT handled as in a fresh Python process (an in-process CLI test may have left it ignored)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_a_signal_held_in_the_block_is_handled_when_it_ends(python_default_sigint) -> None:
    done = []
    with pytest.raises(KeyboardInterrupt):
        with held_interrupts():
            os.kill(os.getpid(), signal.SIGINT)
            done.append("the rest of the block")
    assert done == ["the rest of the block"]


def test_a_held_interrupt_reaches_a_thread_that_blocks_the_signal(python_default_sigint) -> None:
    """A Ray worker blocks SIGINT and receives its cancel through `_thread.interrupt_main`: handed on through
    the kernel, the interrupt would stay pending for ever and the cancelled task run to its end."""
    signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGINT])
    try:
        with pytest.raises(KeyboardInterrupt):
            with held_interrupts():
                _thread.interrupt_main()
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a SIGINT left pending is dropped as it is unblocked
        signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])


@pytest.mark.parametrize("to_another_thread", [False, True])
def test_a_signal_while_the_handlers_are_put_back_finds_them_all_put_back(python_default_sigint, monkeypatch,
                                                                          to_another_thread: bool) -> None:
    """Ctrl-C just after SIGINT's handler is back and before SIGTERM's is: it still interrupts, and SIGTERM is
    not left with the block's holder (which would swallow every later `kill PID`) — also when the kernel hands
    the signal to another thread of the process, as it may in any process that has imported torch."""
    term = signal.getsignal(signal.SIGTERM)
    real = signal.signal
    done, pressed = threading.Event(), []
    helper = threading.Thread(target=done.wait, daemon=True)
    helper.start()

    def put_back_then_ctrl_c(signum, handler):  # noqa: ANN001, ANN202
        old = real(signum, handler)
        if signum == signal.SIGINT and handler is signal.default_int_handler and not pressed:
            pressed.append(signum)
            if to_another_thread:  # its C handler runs there; this thread runs the Python one at its next check
                signal.pthread_kill(helper.ident, signal.SIGINT)
                time.sleep(0.05)
            else:
                os.kill(os.getpid(), signal.SIGINT)
        return old

    try:
        with pytest.raises(KeyboardInterrupt):
            with held_interrupts():
                monkeypatch.setattr(signal, "signal", put_back_then_ctrl_c)
    finally:
        monkeypatch.undo()
        done.set()
    assert signal.getsignal(signal.SIGTERM) == term


def test_a_holder_left_behind_hands_later_signals_on(monkeypatch) -> None:
    """Should a signal cut the putting back short where no retry can catch it (between two calls), the
    holder left in place passes the next `kill PID` to the handler it stood in for, and steps aside."""
    from s2s.core import signals

    seen = []
    record = lambda signum, _frame: seen.append(signum)  # noqa: E731
    before = signal.signal(signal.SIGTERM, record)
    install = signals._install

    def cut_short_on_putting_back(handlers):  # noqa: ANN001, ANN202
        if handlers.get(signal.SIGTERM) is record:  # putting back: SIGINT's goes in, then an interrupt
            install({sig: h for sig, h in handlers.items() if sig != signal.SIGTERM})
            raise KeyboardInterrupt
        install(handlers)

    try:
        monkeypatch.setattr(signals, "_install", cut_short_on_putting_back)
        with pytest.raises(KeyboardInterrupt):
            with held_interrupts():
                pass
        monkeypatch.undo()
        assert signal.getsignal(signal.SIGTERM) is not record  # the holder is left in place
        for times in (1, 2):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.01)
            assert seen == [signal.SIGTERM] * times and signal.getsignal(signal.SIGTERM) is record
    finally:
        signal.signal(signal.SIGTERM, before)


def test_an_ignored_signal_stays_ignored_after_the_block() -> None:
    previous = signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        with held_interrupts():
            os.kill(os.getpid(), signal.SIGTERM)
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGTERM, previous)


def _cancel() -> None:
    """What Ray does to cancel a task, then a point where Python runs pending handlers."""
    _thread.interrupt_main()
    signal.pthread_sigmask(signal.SIG_BLOCK, [])


@pytest.mark.parametrize("inherited", [signal.SIG_IGN, signal.SIG_DFL, signal.default_int_handler],
                         ids=["ignored", "default", "python"])
def test_a_cancel_interrupts_the_call_however_sigint_was_inherited(inherited) -> None:
    """A command started in the background ignores SIGINT, and so do the Ray workers it starts: Ray's cancel
    (`_thread.interrupt_main`, which does nothing where Python has no handler) was dropped and the task ran
    on until killed."""
    told: list[str] = []
    previous = signal.signal(signal.SIGINT, inherited)
    try:
        with pytest.raises(KeyboardInterrupt):
            cancellable_call(lambda: (_cancel(), told.append("ran on"))[1], before=lambda: told.append("start"),
                             after=lambda: told.append("end"))
        assert told == ["start", "end"] and signal.getsignal(signal.SIGINT) == inherited
    finally:
        signal.signal(signal.SIGINT, previous)


def test_a_cancel_while_the_start_is_told_stops_the_call_before_it_runs(python_default_sigint) -> None:
    told: list[str] = []
    with pytest.raises(KeyboardInterrupt):
        cancellable_call(lambda: told.append("ran"), before=lambda: (_cancel(), told.append("start")),
                         after=lambda: told.append("end"))
    assert told == ["start", "end"] and signal.getsignal(signal.SIGINT) == signal.default_int_handler


def test_a_cancel_while_the_end_is_told_cuts_nothing(python_default_sigint) -> None:
    told: list[str] = []
    try:
        result = cancellable_call(lambda: 42, before=lambda: told.append("start"),
                                  after=lambda: (_cancel(), told.append("end")))
    except KeyboardInterrupt:
        pytest.fail("a cancel while the end was told interrupted the call")
    assert result == 42 and told == ["start", "end"]
    assert signal.getsignal(signal.SIGINT) == signal.default_int_handler


def test_the_handler_is_put_back_when_the_end_fails(python_default_sigint) -> None:
    def fail() -> None:
        raise RuntimeError("the queue is gone")
    with pytest.raises(RuntimeError, match="the queue is gone"):
        cancellable_call(lambda: 42, before=lambda: None, after=fail)
    assert signal.getsignal(signal.SIGINT) == signal.default_int_handler
