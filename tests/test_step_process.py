"""One reproduce step in a process of its own: what comes back when it answers, fails, or dies."""

from __future__ import annotations

import time

import pytest

from s2s.core.errors import Interrupted, S2SError
from s2s.core.pipeline.step_process import StepProcess, StepTraceback, ready
from tests.helpers import step_fns


def _finished(fn, arg, timeout_s: float = 120) -> StepProcess:  # noqa: ANN001
    process = StepProcess(fn, arg, "test/step")
    process.start()
    assert ready([process], timeout_s) == [process]
    process.read_outcome()
    process.reap(10)
    return process


def test_a_step_answers_its_result() -> None:
    assert _finished(step_fns.answer, "dyn-x@sha256:ab").result() == "dyn-x@sha256:ab"


def test_a_failed_step_raises_its_error_with_the_traceback_from_its_own_process() -> None:
    process = _finished(step_fns.fail, "bug deep inside")
    with pytest.raises(ValueError, match="bug deep inside") as raised:
        process.result()
    cause = raised.value.__cause__
    assert isinstance(cause, StepTraceback) and "deep_inside" in str(cause)


def test_a_step_that_ends_without_answering_says_how_it_ended() -> None:
    process = _finished(step_fns.exit_without_answer, 3)
    with pytest.raises(S2SError, match=r"step test/step ended without an answer \(exit code 3"):
        process.result()


def test_a_step_that_dies_is_seen_at_once_although_a_grandchild_holds_its_pipe() -> None:
    began = time.monotonic()
    process = _finished(step_fns.die_leaving_a_grandchild, 60)  # its group, the grandchild with it, is killed
    assert time.monotonic() - began < 30
    with pytest.raises(S2SError, match="exit code 7"):
        process.result()


def test_a_step_stopped_on_its_own_fails_as_interrupted_instead_of_interrupting_the_run() -> None:
    with pytest.raises(Interrupted, match="step test/step was interrupted"):
        _finished(step_fns.interrupted, None).result()
