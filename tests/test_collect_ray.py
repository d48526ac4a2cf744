"""`s2s collect --executor ray`: each worker's slice a task of a real local Ray instance (the ``local_ray`` fixture)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from s2s.core import cluster
from s2s.core.registry import Registry
from s2s.core.registry.maintenance import verify
from s2s.core.stages.collect import CollectConfig, run
from tests.processes import Beside, STARTUP_S, holder_of, started_in_the_background, typed_at_a_terminal, wait_for

ray = pytest.importorskip("ray")

TWO_LAYOUTS = CollectConfig(surfaces=("asphalt", "mixed"), duration="20s", workers=2, seed=3)
ONE_SLICE = CollectConfig(surfaces=("mixed",), duration="90s", workers=1, seed=5)


def test_ray_workers_make_the_dataset_the_local_workers_make(tmp_path, local_ray, monkeypatch) -> None:
    local = run(TWO_LAYOUTS, Registry(tmp_path / "local"), show_progress=False)
    calls = []
    as_ray_tasks = cluster.ray_results
    monkeypatch.setattr(cluster, "ray_results", lambda *args: calls.append(args[1]) or as_ray_tasks(*args))
    remote = run(TWO_LAYOUTS, Registry(tmp_path / "ray"), show_progress=False, executor="ray")
    assert [len(tasks) for tasks in calls] == [4]  # two layouts × two slices, as Ray tasks
    assert remote.digest == local.digest  # the same rows, logs, summary and config
    assert [f.path for f in remote.files if f.path.endswith(".mcap")] == [
        "raw/asphalt-0.mcap", "raw/asphalt-1.mcap", "raw/mixed-0.mcap", "raw/mixed-1.mcap"]


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGTERM])  # a process killed; a node shutting down
def test_a_worker_killed_mid_slice_is_retried_and_the_dataset_published_once(tmp_path, local_ray, how) -> None:
    expected = run(ONE_SLICE, Registry(tmp_path / "local"), show_progress=False)
    registry = Registry(tmp_path / "ray")
    killed: list[int] = []

    def kill_the_writer_of_a_log() -> None:  # the worker that writes a log (a Ray worker)
        pid = wait_for(lambda: next(filter(None, map(holder_of, (registry.root / "runs").glob("*/raw/*.mcap.partial"))),
                                    None), STARTUP_S)
        os.kill(pid, how)
        killed.append(pid)

    killer = Beside(kill_the_writer_of_a_log)
    got = run(ONE_SLICE, registry, show_progress=False, executor="ray")
    killer.join()
    assert killed, "no worker was caught writing its log: the test proved nothing"
    assert got.digest == expected.digest
    assert [v.ref for v in registry.list()] == [got.ref]  # one version, nothing else published
    assert verify(registry) == (1, []) and not list((registry.root / "runs").iterdir())  # no run folder left


# Ray cancels a task by SIGINT; started in the background, the command and its Ray workers inherit it ignored.
@pytest.mark.parametrize("started", [typed_at_a_terminal, started_in_the_background])
def test_kill_pid_stops_a_ray_collect_with_its_logs_finished_and_nothing_published(tmp_path, started) -> None:
    registry = tmp_path / "reg"
    command = [sys.executable, "-m", "s2s", "--registry", str(registry), "collect", "--duration", "20m",
               "--workers", "2", "--executor", "ray"]  # a Ray instance of its own, started by the command
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=started)
    try:
        wait_for(lambda: len(list((registry / "runs").glob("*/raw/*.mcap.partial"))) == 2, timeout_s=STARTUP_S)
        proc.send_signal(signal.SIGTERM)  # `kill PID`: Ray's own SIGTERM handler must not take it
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode != 0 and "collect stopped by a signal: no dataset published" in err
    assert Registry(registry).list() == []
    # The logs stay in the run folder, each finished by its task at the end of a control step.
    logs = sorted(p.name for p in registry.glob("runs/*/raw/*"))
    assert logs == ["mixed-0.mcap", "mixed-1.mcap"], err[-2000:]
