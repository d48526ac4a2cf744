"""A Ray cluster of three nodes on this machine (``ray.cluster_utils.Cluster``: a raylet of its own for each)
and one lost in the middle of the work — what a lab's cluster does when a machine dies."""

from __future__ import annotations

from pathlib import Path

import pytest

from s2s.core.pipeline.plan import Step
from s2s.core.pipeline.reproduce import Runner, run_steps
from s2s.core.registry import Registry
from s2s.core.registry.maintenance import verify
from s2s.core.stages.collect import CollectConfig, run
from tests.processes import Beside, STARTUP_S, holder_of, wait_for

cluster_utils = pytest.importorskip("ray.cluster_utils")

TWO_SLICES = CollectConfig(surfaces=("mixed",), duration="4m", workers=2, seed=7)  # slices long enough to catch


@pytest.fixture
def three_nodes():
    """A head that runs no tasks (num_cpus 0: it holds the driver) and two worker nodes of one CPU each."""
    cluster = cluster_utils.Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    workers = [cluster.add_node(num_cpus=1) for _ in range(2)]
    cluster.wait_for_nodes()
    yield cluster, workers
    cluster.shutdown()


def test_a_node_lost_mid_slice_is_retried_on_another_and_the_dataset_published_once(tmp_path, three_nodes) -> None:
    cluster, (doomed, _) = three_nodes
    expected = run(TWO_SLICES, Registry(tmp_path / "local"), show_progress=False)
    registry = Registry(tmp_path / "ray")
    removed = []

    def lose_a_node_once_both_slices_write() -> None:
        writers = wait_for(lambda: len(held := _writers(registry)) == 2 and held, timeout_s=STARTUP_S)
        log, pid = next((path, pid) for path, pid in writers.items() if _parent_pid(pid) == _raylet_pid(doomed))
        cluster.remove_node(doomed, allow_graceful=False)  # its raylet and workers killed, as a machine lost
        wait_for(lambda: _exited(pid), timeout_s=30)
        removed.append(log.exists())  # its writer gone, its log unfinished: the slice must be driven again

    remover = Beside(lose_a_node_once_both_slices_write)
    got = run(TWO_SLICES, registry, show_progress=False, executor="ray", ray_address=cluster.address)
    remover.join()
    assert removed == [True], "the node was not removed mid-slice: the test proved nothing"
    assert got.digest == expected.digest  # the lost slice driven again from its seed on the other node
    assert [v.ref for v in registry.list()] == [got.ref]
    assert verify(registry) == (1, []) and not list((registry.root / "runs").iterdir())


def test_a_node_lost_mid_step_is_retried_on_another_and_the_step_published_once(tmp_path, three_nodes) -> None:
    cluster, nodes = three_nodes
    steps = [Step("collect/mixed", "collect", {"surfaces": ["mixed"], "duration": "2m", "workers": 1, "seed": 7})]
    expected = run_steps(steps, Registry(tmp_path / "local"), Runner("test"), log=lambda _: None)[0].version
    registry = Registry(tmp_path / "ray")
    removed = []

    def lose_the_node_of_the_step() -> None:
        writer = wait_for(lambda: next(iter(_writers(registry).values()), None), timeout_s=STARTUP_S)
        cluster.remove_node(next(node for node in nodes if _raylet_pid(node) == _parent_pid(writer)),
                            allow_graceful=False)
        removed.append(True)

    remover = Beside(lose_the_node_of_the_step)
    lines: list[str] = []
    [outcome] = run_steps(steps, registry, Runner("test", executor="ray", ray_address=cluster.address),
                          log=lines.append)
    remover.join()
    assert removed, "the step's node was not removed while it ran: the test proved nothing"
    assert outcome.version.digest == expected.digest and [v.ref for v in registry.list()] == [outcome.version.ref]
    assert verify(registry) == (1, []), lines


def _writers(registry: Registry) -> dict[Path, int]:
    """Each log being written in the registry's run folders, and the PID of the process writing it."""
    held = {path: holder_of(path) for path in (registry.root / "runs").glob("*/raw/*.mcap.partial")}
    return {path: pid for path, pid in held.items() if pid}


def _exited(pid: int) -> bool:
    """Whether ``pid`` has exited (gone, or a zombie not yet reaped)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0] == "Z"
    except FileNotFoundError:
        return True


def _parent_pid(pid: int) -> int | None:
    """The parent's PID, or None once ``pid`` has exited."""
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[1])
    except FileNotFoundError:
        return None


def _raylet_pid(node) -> int:  # noqa: ANN001 — ray._private.node.Node
    return node.all_processes["raylet"][0].process.pid
