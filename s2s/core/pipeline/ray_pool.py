"""Steps as Ray tasks: ``s2s reproduce --executor ray [--ray-address auto|HOST:PORT]`` (the ``ray`` extra).

The same scheduling as the local executor (:mod:`s2s.core.pipeline.jobs`: a step starts once the steps it
reads are done, at most ``--jobs`` at once, a stage that runs alone with nothing beside it); each step is a
Ray task asking for as many CPUs as the threads it is given (at most the largest node's), so Ray places it
on a node with room, in a worker process of its own. Without an address a new local Ray instance is started
for the run and stopped after it (:class:`s2s.core.cluster.RaySession`).

Every task publishes into the one registry itself, so the registry must be on a filesystem every node mounts
at the same path (docs/reproduce.md). A task whose worker dies is retried by Ray; the retry first looks for
a version stamped with the step's key — one the dead attempt committed before dying — and returns it rather
than publishing the step twice (:func:`s2s.core.pipeline.jobs.run_child`).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from s2s.core.cluster import RETRIES, RaySession
from s2s.core.pipeline.jobs import STEP_GRACE_S, ChildStep, Slots, run_child
from s2s.core.pipeline.plan import Step


class RayResult:
    """A finished task's outcome: :meth:`result` returns its digest ref or raises the step's own error."""

    def __init__(self, session: RaySession, ref: Any, step: Step):
        self.session, self.ref, self.step = session, ref, step

    def result(self) -> str:
        return self.session.get(self.ref, f"step {self.step.id}")


class RayPool(Slots):
    """Steps as Ray tasks on the cluster at ``address`` (empty: a local instance for this run)."""

    def __init__(self, jobs: int, address: str):
        super().__init__(jobs)
        self.session = RaySession(address)
        # One step per worker process (max_calls=1): its memory, threads and heap mode end with it, as locally.
        self.task = self.session.remote(run_child, max_retries=RETRIES, max_calls=1)

    def __enter__(self) -> RayPool:
        return self

    def __exit__(self, kind: type | None, *_: object) -> None:
        if kind is not None and self.running:  # an interrupt, or the run failed: stop the steps in flight
            self.session.stop(list(self.running), STEP_GRACE_S)
        self.session.close()

    def submit(self, step: Step, task: ChildStep) -> None:
        # A Ray worker's signals and process group are Ray's; a step asks for no more CPUs than a node has
        # (more would wait for ever), and uses as many threads as it asked for.
        cpus = min(task.threads, self.session.node_cpus)
        remote = dataclasses.replace(task, own_group=False, threads=cpus)
        ref = self.task(remote, num_cpus=cpus)
        self.running[ref] = (step, time.perf_counter())

    def finished(self) -> list[tuple[Step, float, RayResult]]:
        """Wait for at least one running task; return those done with their seconds and results."""
        ready, _ = self.session.ray.wait(list(self.running), num_returns=1)
        out = []
        for ref in ready:
            step, began = self.running.pop(ref)
            out.append((step, time.perf_counter() - began, RayResult(self.session, ref, step)))
        return out
