from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from s2s.cli.app import app
from s2s.core import heap
from s2s.core.registry import Registry

REPO = Path(__file__).resolve().parent.parent


def _share_the_cores_between_workers() -> None:
    """Under pytest-xdist each worker gets its share of the cores, it and the s2s processes it starts:
    torch's default (every core per process) would oversubscribe them."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers > 1:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        threads = max(1, cores // workers)  # the cores this process may run on, as xdist's -n auto counts them
        os.environ["OMP_NUM_THREADS"] = str(threads)
        torch.set_num_threads(threads)


_share_the_cores_between_workers()
# In-process CLI calls would switch the whole test process to --heap retain for good, so a test's allocator
# would depend on which tests ran before it: every test runs on glibc's defaults unless it asks otherwise.
os.environ.setdefault(heap.ENV_VAR, heap.SYSTEM)


@pytest.fixture
def registry(tmp_path: Path) -> Registry:
    reg = Registry(tmp_path / "registry")
    yield reg
    reg.close()


class Cli:
    """Runs ``s2s --registry <tmp> …`` in-process and keeps stdout and stderr apart."""

    def __init__(self, registry_path: Path):
        self.registry_path = registry_path
        self.runner = CliRunner()

    def __call__(self, *args: str):
        return self.runner.invoke(app, ["--registry", str(self.registry_path), *args], catch_exceptions=False)


@pytest.fixture
def cli(registry: Registry) -> Cli:
    return Cli(registry.root)


def run_s2s(*args: str, env: dict[str, str] | None = None, cwd: Path | None = None,
            timeout: float = 300) -> subprocess.CompletedProcess:
    """The real console entry point in a subprocess, as a user would run it."""
    return subprocess.run([sys.executable, "-m", "s2s", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, cwd=cwd, timeout=timeout)


@pytest.fixture(scope="module")
def local_ray():
    """A real local Ray instance for the module, with this machine's cores (so a step gets the threads under
    Ray that it gets locally)."""
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=os.cpu_count(), include_dashboard=False, configure_logging=False)
    yield ray
    ray.shutdown()
