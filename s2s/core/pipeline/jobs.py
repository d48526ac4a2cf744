"""Steps side by side: ``s2s reproduce --jobs N`` runs up to N steps at once, each in a fresh process.

A step starts as soon as every step it reads (its ``@`` inputs) is done, in plan order among those ready.
The machine is shared out: each step gets ``cores // N`` torch threads and its run-only worker count divided
by N, and the parent's heap mode (``--heap``). Stages whose timings are results or that drive workers of
their own (``Stage.alone``: collect, deploy, efficiency, report) run with the whole machine and nothing
beside them; once one is ready, no later step starts before it (plan order). A step that fails fails its
dependents, which are not run; every other step still runs, and the first failure is raised at the end —
a step whose process dies (killed, out of memory) included: rerun to resume. An interrupt stops every
running step and the workers it started (each step runs in a process group of its own; each finishes the
file it is writing, a PPO run keeps its checkpoint) and is raised.

Each step publishes into the one registry from its own process (the registry takes concurrent publishers,
docs/registry.md), stamped with its step key in the same transaction, so a rerun resumes exactly as the
one-at-a-time runner does.
"""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from s2s.core import heap
from s2s.core.config import Config
from s2s.core.parallel import GRACE_S
from s2s.core.pipeline.plan import Step
from s2s.core.pipeline.stages import STAGES
from s2s.core.pipeline.step_process import StepProcess, ready
from s2s.core.registry import Registry, Version
from s2s.core.registry.refs import digest_ref
from s2s.core.signals import held_interrupts, ignoring_interrupts, terminate_as_interrupt


STEP_KEY = "reproduce_step"  # metadata every step's artifact carries: the key a rerun finds it by
STEP_GRACE_S = 2 * GRACE_S  # an interrupted step's grace: as long as it gives its own workers, and as much again


@dataclass(frozen=True)
class ChildStep:
    """What a process needs to run one step: the registry, the stage, its resolved config, its stamps, and
    its share of the machine."""

    root: Path
    stage: str
    config: dict[str, Any]
    stamps: dict[str, Any]
    threads: int
    heap: str  # core.heap mode
    show_progress: bool
    label: str  # the step id, in error messages
    rerun: bool  # run it even when a version with its stamps exists (the report: always rebuilt)
    own_group: bool = True  # a local child process: a process group of its own, SIGTERM as an interrupt


def run_child(task: ChildStep) -> str:
    """Run one step in this process; returns the digest ref of the version it published — or, when a
    version with the step's stamps already exists (an earlier attempt published it and then died: a Ray
    retry), of that one, so a retried step is never published twice."""
    if task.own_group:
        os.setpgrp()  # a group of its own with the workers it starts: an interrupt reaches them all (Pool)
        terminate_as_interrupt()
    heap.configure(task.heap)
    torch.set_num_threads(task.threads)
    stage = STAGES[task.stage]
    config = stage.config.from_dict(task.config, source=f"reproduce step {task.label}")
    registry = Registry(task.root)
    try:
        key = task.stamps.get(STEP_KEY)
        done = None if task.rerun or key is None else \
            published_for(registry, stage.kind, key)  # as a resume finds it
        if done is None:
            with registry.stamped(stage.kind, **task.stamps):
                done = stage(config, registry, show_progress=task.show_progress, **stage.run_kwargs)
        return digest_ref(done.name, done.digest)
    finally:
        registry.close()


def share(config: dict[str, Any], run_only: tuple[str, ...], jobs: int) -> dict[str, Any]:
    """``config`` with its run-only ``workers`` (if any) divided among ``jobs`` steps, at least 1."""
    if "workers" in run_only and "workers" in config:
        return {**config, "workers": max(1, int(config["workers"]) // jobs)}
    return config


def threads_per_job(jobs: int) -> int:
    return max(1, (os.cpu_count() or 1) // jobs)


def published_for(registry: Registry, kind: str, key: str) -> Version | None:
    """The newest version of ``kind`` that a step with ``key`` published, if any."""
    return registry.newest(kind, where=lambda v: v.metadata.get(STEP_KEY) == key)


def child_step(step: Step, config: Config, stamps: dict[str, Any], root: Path, jobs: int,
               show_progress: bool) -> ChildStep:
    """What runs ``step`` in a process of its own, with its share of the machine (all of it when it runs
    alone)."""
    shares = 1 if STAGES[step.stage].alone else jobs
    return ChildStep(root, step.stage, share(config.to_dict(), type(config).RUN_ONLY, shares), stamps,
                     threads_per_job(shares), heap.mode(), show_progress, step.id, rerun=STAGES[step.stage].rebuilt)


def inputs_of(step: Step) -> set[str]:
    """The step ids whose artifacts ``step`` reads (its ``@`` settings, alone or in lists)."""
    values = [v for value in step.settings.values() for v in (value if isinstance(value, (list, tuple)) else [value])]
    return {v[1:] for v in values if isinstance(v, str) and v.startswith("@")}


def dependencies(steps: list[Step]) -> dict[str, set[str]]:
    """Each step's id → the ids of the steps it must wait for: those it reads, or for a stage that is
    rebuilt from everything (the report), every other step."""
    return {step.id: {s.id for s in steps if s is not step} if STAGES[step.stage].rebuilt else inputs_of(step)
            for step in steps}


def levels(steps: list[Step]) -> list[list[Step]]:
    """The plan as a graph, by depth: a step's level is one more than the deepest step it waits for
    (:func:`dependencies`). The number of levels is the critical path in steps; the largest level is how
    many steps could run at once."""
    needs, depth = dependencies(steps), {}
    for step in steps:  # plan order puts every input first; a rebuilt step comes last
        depth[step.id] = 1 + max((depth[need] for need in needs[step.id]), default=-1)
    out: list[list[Step]] = [[] for _ in range(max(depth.values(), default=-1) + 1)]
    for step in steps:
        out[depth[step.id]].append(step)
    return out


class Slots:
    """Which steps run now, and whether another may start: at most ``jobs``, and one that runs alone with
    nothing beside it. What runs them is a subclass's: :class:`Pool` (local processes) or
    :class:`s2s.core.pipeline.ray_pool.RayPool`."""

    def __init__(self, jobs: int):
        self.jobs = jobs
        self.running: dict[Any, tuple[Step, float]] = {}  # a running step's handle → (step, start time)

    def busy(self, alone: bool) -> bool:
        """Whether a step (``alone``: one that needs the machine to itself) must wait for a free slot."""
        if not self.running:
            return False
        if alone or any(STAGES[step.stage].alone for step, _ in self.running.values()):
            return True
        return len(self.running) >= self.jobs


class Pool(Slots):
    """Up to ``jobs`` steps, each in a spawned process of its own (:class:`StepProcess`)."""

    def __enter__(self) -> Pool:
        return self

    def __exit__(self, kind: type | None, *_: object) -> None:
        if kind is not None and self.running:  # an interrupt, or the parent failed: stop the steps in flight
            self._interrupt()

    def _interrupt(self) -> None:
        """SIGTERM to each step's process group (the step and its workers), as long a grace as a step gives
        its own workers and as much again, then SIGKILL to whatever is left of those groups — also when a
        second signal cuts the grace short."""
        steps = list(self.running)
        try:
            for step in steps:
                step.signal(signal.SIGTERM)
            deadline, left = time.monotonic() + STEP_GRACE_S, list(steps)
            while left and (remaining := deadline - time.monotonic()) > 0:
                for answered in ready(left, remaining):
                    answered.read_outcome()
                    left.remove(answered)
        finally:
            with ignoring_interrupts():  # a third signal must not leave a step unkilled
                for step in steps:
                    step.signal(signal.SIGKILL)
                for step in steps:
                    step.reap(GRACE_S)

    def submit(self, step: Step, task: ChildStep) -> None:
        process = StepProcess(run_child, task, step.id)
        with held_interrupts():  # started and registered together: an interrupt never misses a running step
            process.start()
            self.running[process] = (step, time.perf_counter())

    def finished(self) -> list[tuple[Step, float, StepProcess]]:
        """Wait for at least one running step; return those done with their seconds and processes (whose
        ``result()`` gives the digest ref published, or raises the step's failure)."""
        out = []
        for process in ready(list(self.running)):
            process.read_outcome()
            process.reap(GRACE_S)  # after its answer it only has to exit; still in ``running`` meanwhile
            step, began = self.running.pop(process)
            out.append((step, time.perf_counter() - began, process))
        return out
