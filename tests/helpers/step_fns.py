"""Module-level functions for StepProcess tests (a spawned process imports what it runs)."""

from __future__ import annotations

import os
import time


def answer(value: str) -> str:
    return value


def fail(message: str) -> None:
    def deep_inside() -> None:
        raise ValueError(message)
    deep_inside()


def exit_without_answer(code: int) -> None:
    os._exit(code)


def die_leaving_a_grandchild(seconds: float) -> None:
    """Fork a child that holds the answer pipe open for ``seconds``, then die without answering."""
    os.setpgrp()
    if os.fork() == 0:
        time.sleep(seconds)
        os._exit(0)
    os._exit(7)


def interrupted(_: object) -> None:
    raise KeyboardInterrupt  # as `kill` of the step's process makes a stage without a stop of its own do
