"""Ray, the optional extra (``pip install 's2s[ray]'``): a session on a cluster, and a stage's worker tasks run
there (``s2s collect --executor ray``; the study's steps: :mod:`s2s.core.pipeline.ray_pool`).

A session without an address starts a new local Ray instance and stops it after; with one (``auto``,
``HOST:PORT``) it joins that cluster. Inside a Ray worker (a task that starts tasks of its own) the running
session is used as it is.

Worker tasks write where the stage tells them (the registry's run folder), so on a cluster that folder must
be on a filesystem every node mounts at the same path (docs/reproduce.md). A task whose worker dies is
retried by Ray; a stage's tasks are seeded and write their files afresh, so a retry gives the same result.
"""

from __future__ import annotations

import socket
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from s2s.core.errors import ConfigError, S2SError
from s2s.core.parallel import GRACE_S, POLL_S, reporting_to

CONNECT_TIMEOUT_S = 5.0  # for a cluster address to answer at all
RETRIES = 2  # attempts after a worker's death (a node lost, a process killed); a task that raises is not retried
T = TypeVar("T")
R = TypeVar("R")


class RaySession:
    """Ray, connected to the cluster at ``address`` (empty: a local instance for this session) for the block."""

    def __init__(self, address: str):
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
            self.close()
            raise ConfigError("executor = ray: the cluster has no node with a CPU")

    def close(self) -> None:
        if self.started:
            self.ray.shutdown()
            self.started = False

    def __enter__(self) -> RaySession:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def get(self, ref: Any) -> Any:
        """A finished task's value, or the task's own error (an s2s error stays one line)."""
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.RayTaskError as err:  # the task raised: its own error, not Ray's wrapper
            if isinstance(err.cause, S2SError):
                raise err.cause from None
            raise err.cause from RuntimeError(err.traceback_str)  # a bug: keep where it happened
        except self.ray.exceptions.RayError as err:  # the worker died more often than it is retried
            raise S2SError(f"Ray lost the task ({type(err).__name__}): {str(err).splitlines()[0]}") from None

    def stop(self, refs: list[Any]) -> None:
        """Interrupt the tasks (KeyboardInterrupt in each: it finishes the file it writes), give them
        ``GRACE_S``, then end whatever still runs."""
        for ref in refs:
            self.ray.cancel(ref)
        _, running = self.ray.wait(refs, num_returns=len(refs), timeout=GRACE_S)
        for ref in running:
            self.ray.cancel(ref, force=True)


def ray_results(fn: Callable[[T], R], tasks: Sequence[T], address: str,
                on_progress: Callable[[float], None]) -> Iterator[R]:
    """``fn(task)`` for each task as a Ray task of one CPU, each in a fresh worker process, yielded in task
    order as soon as it and every task before it are done; what the tasks report
    (:func:`s2s.core.parallel.report`) reaches ``on_progress``."""
    from ray.util.queue import Queue

    with RaySession(address) as session:
        progress = Queue()
        remote = session.ray.remote(num_cpus=1, max_retries=RETRIES, max_calls=1)(_reporting_task)
        pending = {remote.remote(fn, task, progress): i for i, task in enumerate(tasks)}
        finished: dict[int, R] = {}
        following = 0  # the next task to yield
        try:
            while pending or following < len(tasks):
                done, _ = session.ray.wait(list(pending), num_returns=len(pending), timeout=POLL_S)
                _drain(progress, on_progress)
                for ref in done:
                    finished[pending.pop(ref)] = session.get(ref)  # a failed task raises here, at once
                while following in finished:
                    yield finished.pop(following)
                    following += 1
        except BaseException:  # an interrupt, a task that failed, or a caller that stopped reading
            session.stop(list(pending))
            raise
        _drain(progress, on_progress)


def _reporting_task(fn: Callable[[T], R], task: T, progress: Any) -> R:
    with reporting_to(progress):
        return fn(task)


def _drain(progress: Any, on_progress: Callable[[float], None]) -> None:
    waiting = progress.qsize()
    if waiting:
        for amount in progress.get_nowait_batch(waiting):
            on_progress(amount)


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
