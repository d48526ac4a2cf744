"""`s2s collect --executor ray`: each worker's slice a task of a real local Ray instance (``ray.init(num_cpus=2)``)."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest

from s2s.core.errors import ConfigError
from s2s.core.registry import Registry
from s2s.core.registry.maintenance import verify
from s2s.core.stages.collect import CollectConfig, run

ray = pytest.importorskip("ray")

TWO_LAYOUTS = CollectConfig(surfaces=("asphalt", "mixed"), duration="20s", workers=2, seed=3)
ONE_SLICE = CollectConfig(surfaces=("mixed",), duration="90s", workers=1, seed=5)


@pytest.fixture(scope="module")
def local_ray():
    ray.init(address="local", num_cpus=2, include_dashboard=False, configure_logging=False)
    yield
    ray.shutdown()


def test_ray_workers_make_the_dataset_the_local_workers_make(tmp_path, local_ray) -> None:
    local = run(TWO_LAYOUTS, Registry(tmp_path / "local"), show_progress=False)
    remote = run(TWO_LAYOUTS, Registry(tmp_path / "ray"), show_progress=False, executor="ray")
    assert remote.digest == local.digest  # the same rows, logs, summary and config
    assert [f.path for f in remote.files if f.path.endswith(".mcap")] == [
        "raw/asphalt-0.mcap", "raw/asphalt-1.mcap", "raw/mixed-0.mcap", "raw/mixed-1.mcap"]


def test_a_worker_killed_mid_slice_is_retried_and_the_dataset_published_once(tmp_path, local_ray) -> None:
    expected = run(ONE_SLICE, Registry(tmp_path / "local"), show_progress=False)
    registry = Registry(tmp_path / "ray")
    killed: list[int] = []
    killer = threading.Thread(target=_kill_the_writer_of_a_log, args=(registry.root / "runs", killed), daemon=True)
    killer.start()
    got = run(ONE_SLICE, registry, show_progress=False, executor="ray")
    killer.join(timeout=5)
    assert killed, "no worker was caught writing its log: the test proved nothing"
    assert got.digest == expected.digest
    assert [v.ref for v in registry.list()] == [got.ref]  # one version, nothing else published
    assert verify(registry) == (1, []) and not list((registry.root / "runs").iterdir())  # no run folder left


def test_a_ray_address_with_the_local_executor_is_one_line(tmp_path) -> None:
    with pytest.raises(ConfigError, match="ray_address = 'auto' is used only with executor = ray"):
        run(TWO_LAYOUTS, Registry(tmp_path / "reg"), show_progress=False, ray_address="auto")
    with pytest.raises(ConfigError, match="executor = 'dask': expected one of local, ray"):
        run(TWO_LAYOUTS, Registry(tmp_path / "reg"), show_progress=False, executor="dask")


def _kill_the_writer_of_a_log(runs: Path, killed: list[int], timeout_s: float = 60.0) -> None:
    """SIGKILL the first process found with an unfinished MCAP log under ``runs`` open (a Ray worker)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not killed:
        for partial in runs.glob("*/raw/*.mcap.partial"):
            pid = _holder_of(partial)
            if pid is not None and pid != os.getpid():
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return
        time.sleep(0.01)


def _holder_of(path: Path) -> int | None:
    target = str(path.resolve())
    for fd_dir in Path("/proc").glob("[0-9]*/fd"):
        try:
            if any(os.readlink(fd) == target for fd in fd_dir.iterdir()):
                return int(fd_dir.parent.name)
        except OSError:  # the process ended, or it is not ours to read
            continue
    return None
