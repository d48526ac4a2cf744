"""The registry under faults: processes killed mid-publish, and many publishers at once."""

from __future__ import annotations

import json
import random
import subprocess
import sys
import time
from pathlib import Path

from s2s.core.registry import Registry, gc, verify
from tests.conftest import REPO, run_s2s

KILLS = 50


def start_publisher(root: Path, name: str, tag: str, count: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tests.helpers.publisher", str(root), name, tag, str(count)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def assert_every_listed_version_is_whole(reg: Registry) -> None:
    for v in reg.list():
        got = reg.get(v.ref)  # verifies every sha256
        assert sorted(f.path for f in got.files) == ["blob.bin", "part0.txt", "part1.txt", "part2.txt", "part3.txt"]
        for k in range(4):
            assert got.path(f"part{k}.txt").read_text() == f"{got.config['tag']}-{got.config['i']}-{k}"


def test_sigkill_at_random_moments_never_leaves_a_partial_version(tmp_path: Path, monkeypatch) -> None:
    from s2s.core.registry import maintenance

    root = tmp_path / "registry"
    rng = random.Random(1234)
    for attempt in range(KILLS):
        proc = start_publisher(root, "killed", f"run{attempt}", 0)
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
        time.sleep(rng.uniform(0.0, 0.25))
        proc.kill()
        proc.wait()
        reg = Registry(root)
        checked, problems = verify(reg)
        assert problems == [], f"after kill {attempt}: {problems}"
        assert_every_listed_version_is_whole(reg)
        reg.close()
    reg = Registry(root)
    versions = reg.list()
    assert len(versions) >= KILLS // 2, "the publisher barely got to publish: the test is not exercising much"
    assert [v.version for v in versions] == list(range(1, len(versions) + 1))
    # Garbage from the kills is swept, and nothing committed is touched.
    monkeypatch.setattr(maintenance, "TMP_GRACE_S", 0.0)
    gc(reg, keep_last=10_000, apply=True)
    assert list(reg.layout.tmp.iterdir()) == []
    assert len(list(reg.layout.manifests.iterdir())) == len(versions)
    assert verify(reg) == (len(versions), [])


def test_eight_processes_publishing_one_name_lose_nothing(tmp_path: Path) -> None:
    root = tmp_path / "registry"
    procs = [start_publisher(root, "shared", f"p{p}", 20) for p in range(8)]
    for proc in procs:
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
        assert "locked" not in err
    reg = Registry(root)
    versions = reg.list()
    assert [v.version for v in versions] == list(range(1, 161))
    assert sorted((v.config["tag"], v.config["i"]) for v in versions) == sorted(
        (f"p{p}", i) for p in range(8) for i in range(20))
    assert verify(reg) == (160, [])


def test_eight_concurrent_cli_adders_times_twenty_files(tmp_path: Path) -> None:
    root = tmp_path / "registry"
    files = tmp_path / "files"
    files.mkdir()
    loop = ("import subprocess, sys\n"
            "for i in range(20):\n"
            "    p = sys.argv[1]\n"
            "    path = f'{sys.argv[2]}/{p}-{i}.txt'\n"
            "    open(path, 'w').write(f'{p} {i}')\n"
            "    r = subprocess.run([sys.executable, '-m', 's2s', '--registry', sys.argv[3], 'registry', 'add', path,"
            " '--kind', 'dataset', '--name', f'file-{p}-{i}'], capture_output=True, text=True)\n"
            "    if r.returncode: sys.exit(r.stderr)\n")
    procs = [subprocess.Popen([sys.executable, "-c", loop, f"p{p}", str(files), str(root)], cwd=REPO,
                              stderr=subprocess.PIPE, text=True) for p in range(8)]
    for proc in procs:
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err
    listed = json.loads(run_s2s("--registry", str(root), "registry", "list", "--json").stdout)
    assert len(listed) == 160
    result = run_s2s("--registry", str(root), "registry", "verify")
    assert result.returncode == 0 and "160 versions checked, 0 problems" in result.stdout


def test_gc_and_reindex_running_beside_publishers_lose_nothing(tmp_path: Path) -> None:
    from s2s.core.registry import reindex

    root = tmp_path / "registry"
    Registry(root).db()  # create it, so the loop below has something to clean from the start
    procs = [start_publisher(root, "busy", f"p{p}", 10) for p in range(4)]
    rounds = 0
    while any(proc.poll() is None for proc in procs):
        reg = Registry(root)
        gc(reg, keep_last=10_000, apply=True)
        if rounds % 3 == 2:
            reindex(reg)
        reg.close()
        rounds += 1
    for proc in procs:
        assert proc.returncode == 0, proc.stderr.read()
    reg = Registry(root)
    assert rounds > 3
    assert len(reg.list()) == 40 and verify(reg) == (40, [])
    assert_every_listed_version_is_whole(reg)
