"""Faults survived, bad input refused, nothing lost (docs/reliability.md lists each case and its test).

Bad input: every case runs the real command and checks what a user sees — one line on stderr naming the input
and what is wrong, a non-zero exit code, no traceback — and that the registry is exactly as before.
Signals: SIGTERM and SIGKILL sent to real `s2s collect` and `s2s train` processes.
"""

from __future__ import annotations

import errno
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from s2s.cli.app import app
from s2s.core.data.mcap_log import log_summary
from s2s.core.registry import Registry
from s2s.core.scenes.artifact import generated_set
from tests.conftest import REPO
from tests.helpers.models import publish_model, publish_policy
from tests.processes import typed_at_a_terminal

TINY_TRAIN = ["--set", "env.worlds=8", "--set", "ppo.minibatch=256", "--set", "train_scenes=8",
              "--set", "ppo.checkpoint_every=1000", "--set", "evaluate=false"]


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """A registry with a real 40-second dataset, an untrained model and a policy on it."""
    root = tmp_path_factory.mktemp("reliability") / "registry"
    result = CliRunner().invoke(app, ["--registry", str(root), "collect", "--surface", "asphalt", "--duration",
                                      "40s", "--set", "raw_log=false"], catch_exceptions=False)
    assert result.exit_code == 0, result.stderr
    reg = Registry(root)
    publish_policy(reg, publish_model(reg, "bicycle"))
    generated_set(reg, "mini-val", 4)
    reg.close()
    return root


@pytest.fixture
def reg_path(base: Path, tmp_path: Path) -> Path:
    """A private copy of the base registry, so each case starts from the same state."""
    shutil.copytree(base, tmp_path / "registry")
    return tmp_path / "registry"


def snapshot(root: Path) -> tuple:
    """What a user would call the registry's content: its versions, stored files and leftover scratch."""
    reg = Registry(root)
    try:
        versions = tuple((v.ref, v.digest) for v in reg.list())
    finally:
        reg.close()
    files = tuple(sorted(str(p.relative_to(root)) for sub in ("objects", "manifests", "refs", "tmp", "runs")
                         for p in (root / sub).rglob("*") if p.is_file()))
    return versions, files


def bad_dataset(edit: Callable[[pa.Table, Path], None]) -> Callable[[Path, Path], list[str]]:
    """A case: the base dataset's table edited (or its file replaced), added as `mine`, then distilled."""
    def make(reg_path: Path, tmp: Path) -> list[str]:
        reg = Registry(reg_path)
        good = reg.get("pybullet-asphalt")
        folder = tmp / "mine"
        shutil.copytree(good.root, folder, dirs_exist_ok=True)
        for path in folder.rglob("*"):
            path.chmod(0o644 if path.is_file() else 0o755)
        edit(pq.read_table(folder / "data.parquet"), folder / "data.parquet")
        reg.add(folder, "mine", "dataset")
        reg.close()
        return ["distill", "--model", "bicycle", "--dataset", "mine", "--set", "epochs=1"]
    return make


def bad_copy(ref: str, kind: str, file: str, data: bytes, *args: str) -> Callable[[Path, Path], list[str]]:
    """A case: artifact ``ref`` copied with ``file`` overwritten by ``data``, added as `mine` with the same
    metadata (so that the damaged file, not a missing field, is what gets refused), then used."""
    def make(reg_path: Path, tmp: Path) -> list[str]:
        reg = Registry(reg_path)
        folder = tmp / "copy"
        original = reg.get(ref)
        shutil.copytree(original.root, folder)
        for path in folder.rglob("*"):
            path.chmod(0o644 if path.is_file() else 0o755)
        (folder / file).write_bytes(data)
        reg.add(folder, "mine", kind, metadata=dict(original.metadata))
        reg.close()
        return list(args)
    return make


def _truncate(_table: pa.Table, path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _nan_row(table: pa.Table, path: Path) -> None:
    vy = table.column("vy").to_numpy().copy()
    vy[7] = np.nan
    pq.write_table(table.set_column(table.column_names.index("vy"), "vy", pa.array(vy)), path)


def fixed(*args: str) -> Callable[[Path, Path], list[str]]:
    return lambda reg_path, tmp: list(args)


def with_file(name: str, text: str, *args: str) -> Callable[[Path, Path], list[str]]:
    """A case whose input is a file written into the test folder (``{}`` in ``args`` is its path)."""
    def make(reg_path: Path, tmp: Path) -> list[str]:
        (tmp / name).write_text(text)
        return [a.replace("{}", str(tmp / name)) for a in args]
    return make


CASES = {
    "corrupt parquet": (bad_dataset(lambda t, p: p.write_bytes(b"PAR1 not really")), "not a readable Parquet"),
    "truncated parquet": (bad_dataset(_truncate), "not a readable Parquet"),
    "missing column": (bad_dataset(lambda t, p: pq.write_table(t.drop(["vx"]), p)), "missing columns vx"),
    "mistyped column": (bad_dataset(lambda t, p: pq.write_table(
        t.set_column(t.column_names.index("step"), "step", pa.array(["x"] * t.num_rows)), p)), "column step is string"),
    "NaN row": (bad_dataset(_nan_row), "column vy has 1 NaN or infinite values (first at row 7)"),
    "corrupt scene set": (bad_copy("scenes-mini-val", "scenes", "agents.parquet", b"PAR1 junk", "evaluate",
                                   "--policy", "policy-test", "--scenes", "mine"), "mine"),
    "corrupt policy weights": (bad_copy("policy-test", "policy", "policy.pt", b"not a torch file", "deploy",
                                        "--policy", "mine", "--runs", "1"), "mine:v1: cannot be loaded"),
    "unknown model": (fixed("distill", "--model", "transformer-xl"), "transformer-xl"),
    "ref that does not resolve": (fixed("train", "--dynamics", "dyn-nope"), "dyn-nope"),
    "ref of the wrong kind": (fixed("train", "--dynamics", "pybullet-asphalt"), "pybullet-asphalt"),
    "malformed ref": (fixed("train", "--dynamics", "dyn bicycle::v"), "dyn bicycle::v"),
    "malformed track JSON": (with_file("bad.json", '{"format": "s2s.track/1", "x_m": [0, 1', "deploy", "--track",
                                       "{}", "--runs", "1"), "bad.json"),
    "track CSV missing a column": (with_file("bad.csv", "x_m,y_m\n0,0\n1,0\n2,1\n", "deploy", "--track", "{}",
                                             "--runs", "1"), "bad.csv"),
    "malformed scene JSON": (with_file("scene.json", '{"objects": [', "scenes", "import", "{}"), "scene.json"),
    "scene JSON of the wrong shape": (with_file("scene2.json", '{"objects": 3, "roads": []}', "scenes", "import",
                                                "{}"), "scene2.json"),
    "bad config value": (fixed("train", "--set", "ppo.lr=-1"), "ppo.lr"),
    "mistyped config value": (fixed("train", "--set", "env.worlds=many"), "env.worlds"),
    "unknown config key": (fixed("distill", "--set", "epochz=3"), "epochz"),
    "malformed TOML file": (with_file("c.toml", "epochs = = 3\n", "distill", "--config", "{}"), "c.toml"),
    "missing TOML file": (fixed("distill", "--config", "/nonexistent/c.toml"), "/nonexistent/c.toml"),
    "unknown scene set": (fixed("evaluate", "--policy", "policy-test", "--scenes", "val-mini"), "val-mini"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_is_one_line_and_leaves_the_registry_unchanged(case: str, reg_path: Path, tmp_path: Path) -> None:
    make, expected = CASES[case]
    args = make(reg_path, tmp_path)
    before = snapshot(reg_path)
    result = CliRunner().invoke(app, ["--registry", str(reg_path), *args], catch_exceptions=False)
    lines = result.stderr.strip().splitlines()
    assert result.exit_code not in (0, None), f"{case}: accepted"
    assert "Traceback" not in result.stderr and len(lines) == 1, f"{case}: {result.stderr}"
    assert expected in lines[0], f"{case}: {lines[0]}"
    assert snapshot(reg_path) == before, f"{case}: the registry changed"


def test_a_registry_path_that_is_a_file_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    result = CliRunner().invoke(app, ["--registry", str(tmp_path / "file"), "distill"], catch_exceptions=False)
    assert result.exit_code != 0 and len(result.stderr.strip().splitlines()) == 1
    assert str(tmp_path / "file") in result.stderr and "Traceback" not in result.stderr


# --- signals ---------------------------------------------------------------------------------------


def _start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "s2s", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait_for(predicate: Callable[[], bool], proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert proc.poll() is None, f"ended early: {proc.communicate()[1][-2000:]}"
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.1)


def _logs(root: Path, pattern: str) -> list[Path]:
    return sorted((root / "runs").glob(f"collect-*/raw/{pattern}"))


def test_sigterm_stops_collect_with_finished_logs_and_no_dataset(tmp_path: Path) -> None:
    root = tmp_path / "registry"
    proc = _start(["--registry", str(root), "collect", "--surface", "asphalt", "--duration", "30m", "--workers", "2"])
    _wait_for(lambda: all(p.stat().st_size > 1e6 for p in _logs(root, "*.partial")) and
              len(_logs(root, "*.partial")) == 2, proc)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert len(stderr.strip().splitlines()[-1:]) == 1 and "no dataset published" in stderr.splitlines()[-1]
    assert "Traceback" not in stderr
    finished = _logs(root, "*.mcap")
    assert len(finished) == 2 and not _logs(root, "*.partial")
    assert all(log_summary(p)["topics"]["/vehicle/state"] > 1000 for p in finished)
    assert Registry(root).list("dataset") == []


def test_ctrl_c_stops_every_worker_between_control_steps_and_starts_no_queued_slice(tmp_path: Path) -> None:
    """Ctrl-C reaches the whole process group and the parent passes SIGTERM on: two signals in each worker
    within a control step. Four slices on two workers: the two running ones end with their logs finished and
    every step whole; the queued ones never start."""
    root = tmp_path / "registry"
    proc = subprocess.Popen([sys.executable, "-m", "s2s", "--registry", str(root), "collect", "--surface", "asphalt",
                             "--surface", "mixed", "--duration", "30m", "--workers", "2"], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=typed_at_a_terminal)
    _wait_for(lambda: len(_logs(root, "*.partial")) == 2 and all(p.stat().st_size > 1e6 for p in _logs(root, "*")),
              proc)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal sends on Ctrl-C
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "no dataset published" in stderr and "Traceback" not in stderr
    logs = sorted(p.name for p in (root / "runs").glob("collect-*/raw/*"))
    assert logs == ["asphalt-0.mcap", "asphalt-1.mcap"], stderr[-2000:]
    substeps = 200 // 10  # the default physics and control rates
    assert all(log_summary(p)["topics"]["/vehicle/state"] % substeps == 0 for p in _logs(root, "*.mcap"))


def test_sigkill_during_collect_leaves_a_recoverable_log_and_no_dataset(tmp_path: Path) -> None:
    root = tmp_path / "registry"
    proc = _start(["--registry", str(root), "collect", "--surface", "asphalt", "--duration", "30m"])
    _wait_for(lambda: any(p.stat().st_size > 2e6 for p in _logs(root, "*.partial")), proc)
    proc.kill()
    proc.communicate(timeout=30)
    assert Registry(root).list("dataset") == []
    partial = _logs(root, "*.partial")[0]
    recovered = subprocess.run([sys.executable, "-m", "s2s", "logs", "recover", str(partial), "--json"],
                               cwd=REPO, capture_output=True, text=True, timeout=120)
    assert recovered.returncode == 0, recovered.stderr
    result = json.loads(recovered.stdout)
    assert result["messages"] > 1000 and log_summary(Path(result["path"]))["topics"]["/vehicle/state"] > 1000


def test_sigterm_stops_train_at_a_checkpoint_and_resume_reaches_the_same_step_count(tmp_path: Path) -> None:
    root = tmp_path / "registry"
    reg = Registry(root)
    publish_model(reg, "bicycle")
    args = ["--registry", str(root), "train", "--steps", "20480", *TINY_TRAIN]
    proc = _start(args)
    _wait_for(lambda: any((root / "runs").glob("train-*")), proc)  # made just before PPO starts
    time.sleep(2.0)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    if proc.returncode == 0:
        pytest.skip("training finished before the signal arrived")
    assert proc.returncode == 130, stderr[-2000:]
    line = stderr.strip().splitlines()[-1]
    assert "stopped by SIGTERM" in line and "--resume" in line and "Traceback" not in stderr
    assert list((root / "runs").glob("train-*/checkpoint.pt")) and reg.list("policy") == []
    done = subprocess.run([sys.executable, "-m", "s2s", *args, "--resume"], cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "resuming from the checkpoint" in done.stderr
    assert reg.get("policy-bicycle-asphalt-full").metrics["steps"] == 20480


# --- disk ------------------------------------------------------------------------------------------


def _file_size_limit(limit_bytes: int) -> Callable[[], None]:
    """A child process whose writes past ``limit_bytes`` fail with EFBIG, as on a full disk (no root needed)."""
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # else the kernel kills the writer instead
    return apply


def test_a_stage_that_runs_out_of_room_publishes_nothing_and_says_so(reg_path: Path) -> None:
    before = snapshot(reg_path)
    done = subprocess.run([sys.executable, "-m", "s2s", "--registry", str(reg_path), "collect", "--surface",
                           "asphalt", "--duration", "2m", "--name", "big"], cwd=REPO, capture_output=True,
                          text=True, timeout=300, preexec_fn=_file_size_limit(1_000_000))
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr[-2000:]
    line = done.stderr.strip().splitlines()[-1]
    assert "no room to write while publishing big" in line and "nothing was published" in line
    assert snapshot(reg_path) == before


def test_a_commit_that_runs_out_of_room_leaves_no_partial_version(registry: Registry, monkeypatch) -> None:
    from s2s.core.errors import RegistryError
    from s2s.core.registry import maintenance, store

    placed = []

    def full_after_one(staged: Path, layout) -> tuple[str, int]:  # noqa: ANN001
        if placed:
            raise OSError(errno.ENOSPC, "No space left on device", str(staged))
        placed.append(staged)
        return real(staged, layout)

    real = store.place_blob
    monkeypatch.setattr(store, "place_blob", full_after_one)
    with pytest.raises(RegistryError, match="no room to write while publishing two.*nothing was published"):
        with registry.publish("two", "dataset") as out:
            (out.path / "a").write_text("a")
            (out.path / "b").write_text("b")
    assert registry.list() == [] and not list(registry.layout.tmp.iterdir())
    assert maintenance.verify(registry)[1] == []
    plan = maintenance.gc(registry, apply=True)  # the one blob placed before the failure is swept
    assert len(plan.files) == 1 and registry.layout.objects in plan.files[0].parents
    assert not list(registry.layout.objects.glob("*/*"))
