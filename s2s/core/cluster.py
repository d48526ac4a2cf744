"""Ray, the optional extra (``pip install 's2s[ray]'``): a session on a cluster, and a stage's worker tasks run
there (``s2s collect --executor ray``; the study's steps: :mod:`s2s.core.pipeline.ray_pool`).

A session without an address starts a new local Ray instance and stops it after; with one (``auto``,
``HOST:PORT``) it joins that cluster. Where Ray is already initialised (a task that starts tasks of its own,
a test) the running session is used as it is, and never stopped here.

Worker tasks write where the stage tells them (the registry's run folder), so on a cluster that folder must
be on a filesystem every node mounts at the same path (docs/reproduce.md). A task whose worker dies is
retried by Ray; a stage's tasks are seeded and write their files afresh, so a retry gives the same result.
"""

from __future__ import annotations

import signal
import socket
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, TypeVar

from s2s.core.errors import ConfigError, S2SError
from s2s.core.parallel import GRACE_S, POLL_S, in_task_order, reporting_to
from s2s.core.signals import cancellable_call

CONNECT_TIMEOUT_S = 5.0  # for a cluster address to answer at all
RETRIES = 2  # attempts after a worker's death (a node lost, a process killed); a task that raises is not retried
STARTED, ENDED = "started", "ended"  # what a task tells its session (RaySession.remote)
T = TypeVar("T")
R = TypeVar("R")


def require_ray() -> Any:
    """The ``ray`` module, or one line saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ConfigError("executor = ray needs Ray: pip install 's2s[ray]'") from None
    return ray


class RaySession:
    """Ray, connected to the cluster at ``address`` (empty: a local instance for this session) for the block."""

    def __init__(self, address: str):
        self.ray = ray = require_ray()
        self.started = not ray.is_initialized()
        if not self.started and address:
            raise ConfigError(f"ray_address = {address!r}: this process is already connected to a Ray cluster")
        if self.started:
            _answers(address)
            with _signal_handlers_kept():  # Ray's own SIGTERM handler would exit without the stages' cleanup
                try:  # "local": a new instance, never a cluster RAY_ADDRESS or `ray start` left on this machine
                    ray.init(address=address or "local", include_dashboard=False, configure_logging=False)
                except Exception as err:  # noqa: BLE001 — ConnectionError, ValueError, …: one line naming it
                    raise ConfigError(f"ray_address = {address or 'local'!r}: {_first_line(err)}") from None
        self.node_cpus = max((int(node["Resources"].get("CPU", 0)) for node in ray.nodes() if node["Alive"]),
                             default=0)
        if self.node_cpus < 1:
            self.close()
            raise ConfigError("executor = ray: the cluster has no node with a CPU")
        self.lifecycle: Any = None  # a queue actor: each task says when it starts and when it has unwound
        self.token_of: dict[Any, str] = {}  # task ref → its token on that queue
        self.running_tokens: set[str] = set()

    def remote(self, fn: Callable[..., R], **options: Any) -> Callable[..., Any]:
        """``fn`` as a Ray task with ``options``: the returned ``submit(*args, **more_options)`` starts one and
        returns its ref. Each task tells the session when it starts and when it has finished unwinding, so
        :meth:`stop` waits for that rather than for Ray to mark it cancelled (which it does at once)."""
        if self.lifecycle is None:
            self.lifecycle = self.queue()
        task = self.ray.remote(**options)(_announced)

        def submit(*args: Any, **more_options: Any) -> Any:
            token = uuid.uuid4().hex
            ref = (task.options(**more_options) if more_options else task).remote(fn, token, self.lifecycle, *args)
            self.token_of[ref] = token
            return ref
        return submit

    def queue(self) -> Any:
        """A Ray queue whose actor lives on this process's node: a worker node lost takes no bookkeeping with
        it (left to Ray, a queue of no CPUs can land on any node, and the run died with that node)."""
        from ray.util.queue import Queue
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        here = NodeAffinitySchedulingStrategy(self.ray.get_runtime_context().get_node_id(), soft=False)
        return Queue(actor_options={"num_cpus": 0, "scheduling_strategy": here})

    def close(self) -> None:
        if self.lifecycle is not None:
            self.lifecycle.shutdown()
            self.lifecycle = None
        if self.started:
            self.ray.shutdown()
            self.started = False

    def __enter__(self) -> RaySession:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def get(self, ref: Any, what: str) -> Any:
        """A finished task's value, or the task's own error (an s2s error stays one line)."""
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.RayTaskError as err:  # the task raised: its own error, not Ray's wrapper
            if isinstance(err.cause, S2SError):
                raise err.cause from None
            raise err.cause from RuntimeError(err.traceback_str)  # a bug: keep where it happened
        except self.ray.exceptions.RayError as err:  # the worker died more often than it is retried
            raise S2SError(f"Ray lost {what} ({type(err).__name__}): {_first_line(err)}") from None

    def stop(self, refs: list[Any], grace_s: float) -> None:
        """Interrupt the tasks (KeyboardInterrupt in each: it finishes the file it writes), give those that
        had started ``grace_s`` to unwind, then end whatever still runs."""
        for ref in refs:
            self.ray.cancel(ref)
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and self._unwinding(refs):
            time.sleep(POLL_S)
        for ref in refs:
            self.ray.cancel(ref, force=True)  # nothing for a task that has ended

    def _unwinding(self, refs: list[Any]) -> bool:
        """Whether any of the tasks has started and not yet ended (after reading what they said so far)."""
        for event, token in _drained(self.lifecycle) if self.lifecycle is not None else []:
            if event == STARTED:
                self.running_tokens.add(token)
            else:
                self.running_tokens.discard(token)
        return any(self.token_of.get(ref) in self.running_tokens for ref in refs)


def ray_results(fn: Callable[[T], R], tasks: Sequence[T], address: str,
                on_progress: Callable[[float], None]) -> Iterator[R]:
    """``fn(task)`` for each task as a Ray task of one CPU, each in a fresh worker process, yielded in task
    order as soon as it and every task before it are done; what the tasks report
    (:func:`s2s.core.parallel.report`) reaches ``on_progress``, a retried task's counted once."""
    with RaySession(address) as session:
        progress, counted = session.queue(), Attempts(on_progress)
        submit = session.remote(_reporting_task, num_cpus=1, max_retries=RETRIES, max_calls=1)
        pending = {submit(fn, task, i, progress): i for i, task in enumerate(tasks)}
        names = {ref: f"task {i + 1} of {len(tasks)}" for ref, i in pending.items()}

        def done_now(refs: list) -> list:
            done, _ = session.ray.wait(refs, num_returns=len(refs), timeout=POLL_S)
            counted.drain(progress)
            return done

        try:
            yield from in_task_order(pending, len(tasks), done_now, lambda ref: session.get(ref, names[ref]))
            counted.drain(progress)
        except BaseException:  # an interrupt, a task that failed, or a caller that stopped reading
            session.stop(list(pending), GRACE_S)
            raise
        finally:
            progress.shutdown()


class Attempts:
    """Progress from the tasks' attempts: what a dead attempt reported is taken back when its retry starts."""

    def __init__(self, on_progress: Callable[[float], None]):
        self.on_progress = on_progress
        self.by_task: dict[int, tuple[str, float]] = {}  # task index → (its latest attempt, what it reported)

    def drain(self, progress: Any) -> None:
        for task, attempt, amount in _drained(progress):
            seen, total = self.by_task.get(task, (attempt, 0.0))
            if seen != attempt:  # a retry: the dead attempt's progress is redone
                self.on_progress(-total)
                total = 0.0
            self.by_task[task] = (attempt, total + amount)
            self.on_progress(amount)


class _Tagged:
    """What a task's :func:`~s2s.core.parallel.report` puts on the queue: its index and attempt with each amount."""

    def __init__(self, queue: Any, task: int):
        self.queue, self.task, self.attempt = queue, task, uuid.uuid4().hex

    def put(self, amount: float) -> None:
        # Sent without waiting for the queue's answer: the simulation never blocks on (or is interrupted in)
        # a call to the driver's progress.
        self.queue.actor.put_nowait.remote((self.task, self.attempt, amount))


def _announced(fn: Callable[..., R], token: str, lifecycle: Any, *args: Any) -> R:
    """``fn(*args)`` inside a Ray worker, telling ``lifecycle`` when it starts and when it has unwound; a cancel
    interrupts ``fn`` alone, never what is told. (One queue actor, messages put in order: a task's end is
    never read before its start.)"""
    return cancellable_call(lambda: fn(*args), before=lambda: lifecycle.put((STARTED, token)),
                            after=lambda: lifecycle.put((ENDED, token)))


def _reporting_task(fn: Callable[[T], R], task: T, index: int, progress: Any) -> R:
    with reporting_to(_Tagged(progress, index)):
        return fn(task)


@contextmanager
def _signal_handlers_kept() -> Iterator[None]:
    """Restore SIGINT's and SIGTERM's handlers after the block (``ray.init`` installs its own)."""
    main = threading.current_thread() is threading.main_thread()
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)} if main else {}
    try:
        yield
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def _drained(queue: Any) -> list:
    """Everything waiting on a Ray ``queue`` now, oldest first (nothing if it is empty; never blocks)."""
    waiting = queue.qsize()
    return queue.get_nowait_batch(waiting) if waiting else []


def _first_line(err: BaseException) -> str:
    return (str(err).splitlines() or [type(err).__name__])[0]


def _answers(address: str) -> None:
    """One line naming ``address`` (HOST:PORT, [IPv6]:PORT, or ray://…) when nothing listens there: Ray
    itself retries such a connection for minutes. ``auto`` and an empty address are Ray's to resolve."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    host = host.removeprefix("[").removesuffix("]")
    if not host or not (port.isascii() and port.isdigit()):
        return
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except (OSError, UnicodeError, ValueError) as err:  # refused, unreachable, a name that is no name
        reason = getattr(err, "strerror", None) or _first_line(err)
        raise ConfigError(f"ray_address = {address!r}: no Ray cluster answers there ({reason})") from None
