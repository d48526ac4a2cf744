"""Steps as Ray tasks: ``s2s reproduce --executor ray [--ray-address auto|HOST:PORT]`` (the ``ray`` extra).

The same scheduling as the local executor (:mod:`s2s.core.pipeline.jobs`: a step starts once the steps it
reads are done, at most ``--jobs`` at once, a stage that runs alone with nothing beside it); each step is a
Ray task asking for as many CPUs as the threads it is given (at most the largest node's), so Ray places it
on a node with room, in a worker process of its own. Without an address a new local Ray instance is started
for the run and stopped after it.

Every task publishes into the one registry itself, so the registry must be on a filesystem every node mounts
at the same path (docs/reproduce.md). A task whose worker dies is retried by Ray; the retry first looks for
a version stamped with the step's key — one the dead attempt committed before dying — and returns it rather
than publishing the step twice (:func:`s2s.core.pipeline.jobs.run_child`).
"""

from __future__ import annotations

import dataclasses
import socket
import time
from typing import Any

from s2s.core.errors import ConfigError, S2SError
from s2s.core.pipeline.jobs import ChildStep, Slots, run_child
from s2s.core.pipeline.plan import Step

CONNECT_TIMEOUT_S = 5.0  # for a cluster address to answer at all
RETRIES = 2  # attempts after a worker's death (a node lost, a process killed); a step that raises is not retried


class RayResult:
    """A finished task's outcome: :meth:`result` returns its digest ref or raises the step's own error."""

    def __init__(self, ref: Any):
        self.ref = ref

    def result(self) -> str:
        import ray

        try:
            return ray.get(self.ref)
        except ray.exceptions.RayTaskError as err:  # the step raised: its own error, not Ray's wrapper
            if isinstance(err.cause, S2SError):
                raise err.cause from None  # one line, as from a local step
            raise err.cause from RuntimeError(err.traceback_str)  # a bug: keep where it happened
        except ray.exceptions.RayError as err:  # the worker died more often than it is retried
            raise S2SError(f"Ray lost the task ({type(err).__name__}): {str(err).splitlines()[0]}") from None


class RayPool(Slots):
    """Steps as Ray tasks on the cluster at ``address`` (empty: a local instance for this run)."""

    def __init__(self, jobs: int, address: str):
        super().__init__(jobs)
        try:
            import ray
        except ImportError:
            raise ConfigError("executor = ray needs Ray: pip install 's2s[ray]'") from None
        self.ray = ray
        self.started = not ray.is_initialized()
        if self.started:
            _answers(address)
            try:  # "local": a new instance, never a cluster RAY_ADDRESS or `ray start` left on this machine
                ray.init(address=address or "local", include_dashboard=False, configure_logging=False)
            except Exception as err:  # noqa: BLE001 — ConnectionError, ValueError, …: one line naming it
                raise ConfigError(f"ray_address = {address or 'local'!r}: {str(err).splitlines()[0]}") from None
        self.node_cpus = max((int(node["Resources"].get("CPU", 0)) for node in ray.nodes() if node["Alive"]),
                             default=0)
        if self.node_cpus < 1:
            self.__exit__(None)
            raise ConfigError("executor = ray: the cluster has no node with a CPU")
        # One step per worker process (max_calls=1): its memory, threads and heap mode end with it, as locally.
        self.task = ray.remote(max_retries=RETRIES, max_calls=1)(run_child)

    def __enter__(self) -> RayPool:
        return self

    def __exit__(self, kind: type | None, *_: object) -> None:
        if kind is not None:  # an interrupt, or the run failed: stop the steps in flight (KeyboardInterrupt in each)
            for ref in self.running:
                self.ray.cancel(ref)
            self.ray.wait(list(self.running), num_returns=len(self.running), timeout=30.0)
        if self.started:
            self.ray.shutdown()

    def submit(self, step: Step, task: ChildStep) -> None:
        # A Ray worker's signals and process group are Ray's; a step asks for no more CPUs than a node has
        # (more would wait for ever), and uses as many threads as it asked for.
        cpus = min(task.threads, self.node_cpus)
        remote = dataclasses.replace(task, own_group=False, threads=cpus)
        ref = self.task.options(num_cpus=cpus).remote(remote)
        self.running[ref] = (step, time.perf_counter())

    def finished(self) -> list[tuple[Step, float, RayResult]]:
        """Wait for at least one running task; return those done with their seconds and results."""
        ready, _ = self.ray.wait(list(self.running), num_returns=1)
        out = []
        for ref in ready:
            step, began = self.running.pop(ref)
            out.append((step, time.perf_counter() - began, RayResult(ref)))
        return out


def _answers(address: str) -> None:
    """One line naming ``address`` (HOST:PORT, or ray://HOST:PORT) when nothing listens there: Ray itself
    retries such a connection for minutes. ``auto`` and an empty address are Ray's to resolve."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as err:
        raise ConfigError(f"ray_address = {address!r}: no Ray cluster answers there ({err.strerror or err})") from None
