"""A registry from someone else is untrusted input: attacks through the real CLI on a real registry.

Each test plants what a hostile or damaged registry could hold, runs the command a user would, and checks:
exit code ≠ 0 with one line naming the input, nothing outside the registry read into it, written or deleted
(contents and mtimes), and the registry's own versions still verifying.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from s2s.core.errors import S2SError
from s2s.core.registry.manifest import digest_of, pretty_json
from tests.conftest import REPO, run_s2s


def snapshot(folder: Path) -> dict[str, tuple[bytes, int]]:
    """Every file under ``folder`` (links not followed): its bytes and mtime."""
    out = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file() and not path.is_symlink():
            out[path.relative_to(folder).as_posix()] = (path.read_bytes(), path.stat().st_mtime_ns)
    return out


@pytest.fixture
def world(tmp_path: Path) -> dict[str, Path]:
    """A registry holding one real dataset (``data``), and a folder beside it that must stay untouched."""
    source = tmp_path / "source"
    (source / "sub").mkdir(parents=True)
    (source / "a.txt").write_text("alpha")
    (source / "sub" / "b.txt").write_text("beta")
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "victim.txt").write_text("do not touch")
    root = tmp_path / "registry"
    assert s2s(root, "registry", "add", str(source), "--kind", "dataset", "--name", "data").returncode == 0
    return {"root": root, "outside": outside, "tmp": tmp_path}


def s2s(root: Path | str, *args: str):  # noqa: ANN201
    return run_s2s("--registry", str(root), *args)


def one_line(result, *fragments: str) -> None:  # noqa: ANN001
    assert result.returncode != 0, result.stdout
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def assert_registry_whole(root: Path) -> None:
    result = s2s(root, "registry", "verify", "data")
    assert result.returncode == 0, result.stdout + result.stderr


def data_record(root: Path) -> dict:
    (path,) = (root / "manifests").glob("*.json")
    return json.loads(path.read_text())


def plant_manifest(root: Path, name: str, files: list[dict]) -> str:
    """A manifest file for a new version of ``name``, with a digest that matches its (hostile) content."""
    record = data_record(root)
    manifest = {**record["manifest"], "name": name, "files": files}
    digest = digest_of(manifest)
    planted = {**record, "manifest": manifest, "digest": digest, "version": 1}
    (root / "manifests" / f"{digest}.json").write_bytes(pretty_json(planted))
    return digest


@pytest.mark.parametrize("bad_path", ["../../outside/victim.txt", "ABSOLUTE", "sub/../../../outside/victim.txt"])
def test_a_manifest_path_out_of_the_root_is_never_indexed_or_served(world: dict[str, Path], bad_path: str) -> None:
    root, outside = world["root"], world["outside"]
    if bad_path == "ABSOLUTE":
        bad_path = str(outside / "victim.txt")
    blob = data_record(root)["manifest"]["files"][0]
    digest = plant_manifest(root, "evil", [{**blob, "path": bad_path}])
    before = snapshot(outside)
    reindexed = s2s(root, "registry", "reindex", "--json")
    (skipped,) = json.loads(reindexed.stdout)["skipped"]
    assert reindexed.returncode == 3 and digest in skipped and "plain relative path" in skipped
    one_line(s2s(root, "registry", "show", "evil"), "evil")
    verified = s2s(root, "registry", "verify", "--json")
    assert verified.returncode == 3 and json.loads(verified.stdout)["problems"][0].startswith(f"manifests/{digest}")
    assert snapshot(outside) == before and sorted(os.listdir(outside)) == ["victim.txt"]
    assert_registry_whole(root)


def test_an_index_row_with_a_digest_that_is_a_path_cannot_make_rm_delete_outside(world: dict[str, Path]) -> None:
    root, outside = world["root"], world["outside"]
    record = data_record(root)
    evil = {**record["manifest"]["files"][0], "sha256": "xx/../../../../outside/victim.txt"}
    record["manifest"]["files"] = [evil]
    with sqlite3.connect(root / "registry.db") as conn:  # a hand-edited index, as a copied registry may hold
        conn.execute("UPDATE version SET record = ?", (json.dumps(record),))
    before = snapshot(outside)
    one_line(s2s(root, "registry", "rm", "data"), "malformed", "reindex")
    assert snapshot(outside) == before
    assert s2s(root, "registry", "reindex").returncode == 0  # the manifest file is the truth: rebuilt from it
    assert_registry_whole(root)


@pytest.mark.parametrize("planted", ["objects/sha256/zz", "refs/data", "tmp"])
def test_gc_never_follows_a_planted_symlink(world: dict[str, Path], planted: str) -> None:
    root, outside = world["root"], world["outside"]
    link = root / planted
    if link.is_dir():
        link.rmdir()
    link.symlink_to(outside, target_is_directory=True)
    old = os.stat(outside / "victim.txt").st_mtime - 3600
    os.utime(outside / "victim.txt", (old, old))  # older than gc's grace period for scratch files
    before = snapshot(outside)
    one_line(s2s(root, "registry", "gc", "--yes"), planted, "symlink")
    assert snapshot(outside) == before
    link.unlink()
    if planted == "tmp":
        link.mkdir()
    assert_registry_whole(root)


def test_add_refuses_links_and_special_files_inside_a_folder(world: dict[str, Path]) -> None:
    root, tmp = world["root"], world["tmp"]
    for name, make in [("passwd-link", lambda p: p.symlink_to(world["outside"] / "victim.txt")),
                       ("zero-link", lambda p: p.symlink_to("/dev/zero")),
                       ("fifo", os.mkfifo)]:
        folder = tmp / f"with-{name}"
        folder.mkdir()
        (folder / "real.txt").write_text("real")
        make(folder / name)
        one_line(s2s(root, "registry", "add", str(folder), "--kind", "dataset", "--name", "mine"), name)
    one_line(s2s(root, "registry", "add", "/dev/null", "--kind", "dataset", "--name", "mine"), "/dev/null")
    os.mkfifo(tmp / "pipe")
    one_line(s2s(root, "registry", "add", str(tmp / "pipe"), "--kind", "dataset", "--name", "mine"), "pipe")
    listed = json.loads(s2s(root, "registry", "list", "--json").stdout)
    assert [v["ref"] for v in listed] == ["data:v1"]
    assert_registry_whole(root)


def test_a_folder_that_is_not_a_registry_is_never_adopted(tmp_path: Path) -> None:
    stranger = tmp_path / "notes"
    (stranger / "tmp").mkdir(parents=True)
    (stranger / "tmp" / "notes.txt").write_text("mine")
    old = os.stat(stranger / "tmp" / "notes.txt").st_mtime - 3600
    os.utime(stranger / "tmp" / "notes.txt", (old, old))
    before = snapshot(stranger)
    one_line(s2s(stranger, "registry", "gc", "--yes"), str(stranger), "not an s2s registry")
    one_line(s2s(stranger, "registry", "list"), "not an s2s registry")
    assert snapshot(stranger) == before and sorted(p.name for p in stranger.rglob("*")) == ["notes.txt", "tmp"]
    one_line(s2s("", "registry", "list"), "registry path is empty")
    source = tmp_path / "x.txt"
    source.write_text("x")
    deep = tmp_path / "no" / "such" / "registry"
    one_line(s2s(deep, "registry", "add", str(source), "--kind", "dataset", "--name", "x"), "does not exist")
    assert not (tmp_path / "no").exists()


def test_a_registry_made_before_the_marker_is_still_read(world: dict[str, Path]) -> None:
    root = world["root"]
    (root / "s2s-registry.json").unlink()
    assert json.loads(s2s(root, "registry", "list", "--json").stdout)[0]["ref"] == "data:v1"
    assert_registry_whole(root)


def test_a_marker_of_another_format_is_refused(world: dict[str, Path]) -> None:
    root = world["root"]
    (root / "s2s-registry.json").write_text(json.dumps({"format": "s2s.registry/9"}))
    one_line(s2s(root, "registry", "list"), "s2s.registry/9")


# --- fuzz: random hostile manifests and planted links ----------------------------------------------------

PARTS = st.sampled_from(["..", ".", "", "a", "sub", "outside", "victim.txt", "x\\y", "\x00", "b.txt"])
HOSTILE_PATHS = st.lists(PARTS, min_size=1, max_size=5).map("/".join) | st.just("/OUTSIDE/victim.txt")
HOSTILE_SHAS = st.sampled_from(["REAL", "xx/../../../../OUTSIDE/victim.txt", "ab", "../" * 8 + "OUTSIDE"]) \
    | st.text(alphabet="0123456789abcdef./", min_size=1, max_size=70)
LINK_SPOTS = ["objects/sha256/zz", "refs/evil", "tmp/old", "manifests/" + "0" * 64 + ".json", "views/" + "1" * 64]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(path=HOSTILE_PATHS, sha=HOSTILE_SHAS,
       name=st.sampled_from(["evil", "data", "bad name/../x", "..", ""]),
       kind=st.sampled_from(["dataset", "nosuchkind", "Bad/../x"]),
       links=st.sets(st.sampled_from(LINK_SPOTS), max_size=3))
def test_no_registry_operation_touches_anything_outside_the_root(template: Path, path: str, sha: str, name: str,
                                                                 kind: str, links: set[str]) -> None:
    with tempfile.TemporaryDirectory() as scratch:
        base = Path(scratch)
        root, outside = base / "registry", base / "outside"
        shutil.copytree(template, root, symlinks=True)
        outside.mkdir()
        (outside / "victim.txt").write_text("do not touch")
        old = os.stat(outside / "victim.txt").st_mtime - 3600
        os.utime(outside / "victim.txt", (old, old))
        real = data_record(root)["manifest"]["files"][0]["sha256"]
        entry = {"path": path.replace("/OUTSIDE", str(outside)), "size": 5,
                 "sha256": real if sha == "REAL" else sha.replace("OUTSIDE", str(outside))}
        record = data_record(root)
        manifest = {**record["manifest"], "name": name, "kind": kind, "files": [entry]}
        digest = digest_of(manifest)
        (root / "manifests" / f"{digest}.json").write_bytes(
            pretty_json({**record, "manifest": manifest, "digest": digest, "version": 2}))
        for spot in links:
            target = root / spot
            target.parent.mkdir(parents=True, exist_ok=True)
            if not target.exists():
                target.symlink_to(outside / ("victim.txt" if spot.endswith(".json") else ""))
        before = snapshot(outside), sorted(os.listdir(base))
        _every_operation(root)
        assert (snapshot(outside), sorted(os.listdir(base))) == before
        assert os.readlink(root / "tmp" / "old") if "tmp/old" in links else True


def _every_operation(root: Path) -> None:
    """Reindex, list, read, verify, repair, gc and remove — each may refuse, none may reach outside."""
    from s2s.core.registry import Registry, gc, reindex, verify

    reg = Registry(root)
    steps = [lambda: reindex(reg), lambda: verify(reg, repair=True), lambda: gc(reg, apply=True)]
    for step in steps:
        with contextlib.suppress(S2SError):
            step()
    with contextlib.suppress(S2SError):
        for version in reg.list():
            with contextlib.suppress(S2SError):
                for entry in reg.get(version.ref).files:
                    reg.get(version.ref).path(entry.path).read_bytes()
            with contextlib.suppress(S2SError):
                reg.remove(version.ref, force=True)
    reg.close()


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real registry (one dataset) that each fuzz example copies."""
    base = tmp_path_factory.mktemp("template")
    source = base / "source"
    source.mkdir()
    (source / "a.txt").write_text("alpha")
    root = base / "registry"
    assert s2s(root, "registry", "add", str(source), "--kind", "dataset", "--name", "data").returncode == 0
    return root


# --- readers verify what they read -------------------------------------------------------------------------


def _dynamics_with_open_loop(root: Path) -> tuple[Path, Path]:
    """A dynamics version holding ``open_loop.json`` (what the report's figure reads): its blob and view."""
    from s2s.core.registry import Registry

    reg = Registry(root)
    curves = {"asphalt": {"model": [0.01, 0.02], "constant_velocity": [0.05, 0.1]}}
    with reg.publish("dyn-x", "dynamics", metadata={"family": "bicycle"}) as out:
        (out.path / "open_loop.json").write_text(json.dumps(curves))
    (entry,) = out.version.files
    reg.close()
    return reg.layout.blob(entry.sha256), reg.layout.view(out.version.digest)


@pytest.mark.parametrize("damage", ["flipped digit", "truncated", "view deleted"])
def test_report_reads_only_verified_files(world: dict[str, Path], damage: str) -> None:
    root = world["root"]
    blob, view = _dynamics_with_open_loop(root)
    os.chmod(blob, 0o644)
    if damage == "flipped digit":
        blob.write_bytes(blob.read_bytes().replace(b"0.02", b"0.92"))
    elif damage == "truncated":
        blob.write_bytes(blob.read_bytes()[:10])
    else:
        shutil.rmtree(view)
    result = s2s(root, "report", "--table", "dynamics")
    if damage == "view deleted":  # the view is only a convenience: rebuilt from the verified blob
        assert result.returncode == 0, result.stderr
        return
    one_line(result, "dyn-x:v1", "open_loop.json")
    assert result.returncode == 3
    assert [v["name"] for v in json.loads(s2s(root, "registry", "list", "--json").stdout)] == ["data", "dyn-x"]



# --- interrupts around the commit --------------------------------------------------------------------------


def test_a_sigterm_during_the_commit_waits_for_it_and_says_the_version_was_published(tmp_path: Path) -> None:
    root = tmp_path / "registry"
    source = tmp_path / "x.txt"
    source.write_text("x")
    proc = subprocess.Popen([sys.executable, "-m", "tests.helpers.slow_commit", "--registry", str(root),
                             "registry", "add", str(source), "--kind", "dataset", "--name", "x"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "committing"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip() == "s2s: interrupted after publishing x:v1"
    assert [v["ref"] for v in json.loads(s2s(root, "registry", "list", "--json").stdout)] == ["x:v1"]
    assert list((root / "tmp").iterdir()) == [], "a staging folder or lock was left behind"
    assert s2s(root, "registry", "verify").returncode == 0


# --- a registry that cannot be written ---------------------------------------------------------------------


def test_a_read_only_registry_is_read_without_writing_and_refuses_writes_in_one_line(world: dict[str, Path],
                                                                                       monkeypatch) -> None:
    from s2s.core.errors import RegistryError
    from s2s.core.registry import Registry, gc, verify
    from s2s.core.registry import store

    root = world["root"]
    before = snapshot(root), sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))
    real_access = os.access
    # Tests run as root, which no permission bit stops; a read-only mount answers os.access like this.
    monkeypatch.setattr(store.os, "access", lambda path, mode: False if mode & os.W_OK and Path(path) == root
                        else real_access(path, mode))
    reg = Registry(root)
    assert reg.read_only
    version = reg.get("data")
    assert version.path("a.txt").read_text() == "alpha"
    assert verify(reg) == (1, []) and gc(reg).versions == []
    for write in (lambda: reg.add(world["tmp"] / "source", "more", "dataset"), lambda: reg.alias("data", "best"),
                  lambda: reg.remove("data"), lambda: gc(reg, apply=True)):
        with pytest.raises(RegistryError, match="is read-only"):
            write()
    reg.close()
    assert (snapshot(root), sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))) == before


# --- found by an adversarial review -------------------------------------------------------------------------


def test_a_run_folder_or_checkpoint_that_is_a_link_is_refused(world: dict[str, Path]) -> None:
    from s2s.core.errors import RegistryError
    from s2s.core.registry import Registry

    reg, outside = Registry(world["root"]), world["outside"]
    (reg.layout.runs).mkdir(exist_ok=True)
    (reg.layout.runs / "train-linked").symlink_to(outside, target_is_directory=True)
    with pytest.raises(RegistryError, match="not a real folder"):
        reg.run_folder("train-linked")
    (reg.layout.runs / "train-mine").mkdir()
    (reg.layout.runs / "train-mine" / "checkpoint.pt").symlink_to(outside / "victim.txt")
    with pytest.raises(RegistryError, match="not a regular file"):
        reg.run_file("train-mine", "checkpoint.pt")
    assert (outside / "victim.txt").read_text() == "do not touch"


def test_a_view_planted_before_a_publish_is_rebuilt_not_trusted(world: dict[str, Path]) -> None:
    from s2s.core.registry import Registry

    reg, outside = Registry(world["root"]), world["outside"]
    (outside / "secret").write_text("SECRET")

    def publish():  # noqa: ANN202 — the same content and config each time: the same digest
        with reg.publish("same", "report", config={"k": 1}) as out:
            (out.path / "report.md").write_text("mine")
        return out.version

    digest = publish().digest
    reg.remove("same")
    planted = reg.layout.view(digest)
    planted.mkdir()
    (planted / "report.md").symlink_to(outside / "secret")
    again = publish()
    assert again.digest == digest and again.path("report.md").read_text() == "mine"
    assert not again.path("report.md").is_symlink()


def test_an_index_row_rewritten_under_its_old_digest_is_refused(world: dict[str, Path]) -> None:
    root = world["root"]
    record = data_record(root)
    record["manifest"]["files"][0]["path"] = "other.txt"  # content changed, digest kept
    with sqlite3.connect(root / "registry.db") as conn:
        conn.execute("UPDATE version SET record = ?", (json.dumps(record),))
    one_line(s2s(root, "registry", "show", "data"), "does not match its digest", "reindex")


def test_a_blob_replaced_by_a_link_is_never_copied_into_a_view(world: dict[str, Path]) -> None:
    root, outside = world["root"], world["outside"]
    (outside / "secret").write_text("SECRET")
    blob = next(p for p in (root / "objects" / "sha256").rglob("*") if p.is_file())
    os.chmod(blob.parent, 0o755)
    blob.unlink()
    blob.symlink_to(outside / "secret")
    shutil.rmtree(next((root / "views").iterdir()))
    result = s2s(root, "registry", "show", "data")
    one_line(result, "not a regular file")
    assert not any(p.read_bytes() == b"SECRET" for p in (root / "views").rglob("*") if p.is_file())


@pytest.mark.parametrize("planted", ["gc.lock", "tmp/stage-abc.lock"])
def test_a_fifo_in_place_of_a_lock_is_one_line_not_a_hang(world: dict[str, Path], planted: str) -> None:
    root = world["root"]
    path = root / planted
    path.unlink(missing_ok=True)
    os.mkfifo(path)
    os.utime(path, (0, 0), follow_symlinks=False)
    one_line(s2s(root, "registry", "gc", "--yes"), "not a regular file")


def test_a_refused_rm_deletes_nothing(world: dict[str, Path]) -> None:
    root, outside = world["root"], world["outside"]
    assert s2s(root, "registry", "alias", "data", "best").returncode == 0
    shutil.rmtree(root / "refs" / "data")
    (root / "refs" / "data").symlink_to(outside, target_is_directory=True)
    before = snapshot(root)
    one_line(s2s(root, "registry", "rm", "data"), "symlink")
    assert snapshot(root) == before


@pytest.mark.parametrize("change", ["deep", "nan metric", "huge version", "long name", "file under a file"])
def test_malformed_manifests_are_skipped_by_reindex_in_one_report(world: dict[str, Path], change: str) -> None:
    root = world["root"]
    record = data_record(root)
    entry = record["manifest"]["files"][0]
    if change == "deep":
        (root / "manifests" / ("a" * 64 + ".json")).write_text("[" * 200_000 + "]" * 200_000)
    else:
        files = {"long name": [{**entry, "path": "a" * 300}],
                 "file under a file": [entry, {**entry, "path": entry["path"] + "/inner"}]}.get(change, [entry])
        manifest = {**record["manifest"], "name": "evil", "files": files}
        planted = {**record, "manifest": manifest, "digest": digest_of(manifest), "version": 1}
        planted["version"] = 2**64 if change == "huge version" else 1
        text = json.dumps(planted).replace('"metrics": {}', '"metrics": {"x": NaN}') if change == "nan metric" \
            else json.dumps(planted)
        if change == "nan metric":
            assert "NaN" in text
        (root / "manifests" / f"{planted['digest']}.json").write_text(text)
    reindexed = s2s(root, "registry", "reindex", "--json")
    assert reindexed.returncode == 3 and "Traceback" not in reindexed.stderr, reindexed.stderr[-1500:]
    assert len(json.loads(reindexed.stdout)["skipped"]) == 1
    assert_registry_whole(root)


def test_names_with_markup_and_control_characters_print_as_text(world: dict[str, Path]) -> None:
    root, tmp = world["root"], world["tmp"]
    odd = tmp / "odd"
    (odd / "[").mkdir(parents=True)
    (odd / "[" / "bold]").write_text("x")
    assert s2s(root, "registry", "add", str(odd), "--kind", "dataset", "--name", "odd").returncode == 0
    shown = s2s(root, "registry", "show", "odd")
    assert shown.returncode == 0 and "[/bold]" in shown.stdout, shown.stderr
    (odd / "esc\x1b[31m").write_text("y")
    refused = s2s(root, "registry", "add", str(odd), "--kind", "dataset", "--name", "odd")
    one_line(refused, "control characters")
    assert "\x1b" not in refused.stderr and "\\x1b" in refused.stderr
