"""Registry behaviour through its Python API: refs, dedupe, atomic publish, integrity, gc, rm, reindex."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from s2s.core.errors import IntegrityError, RefError, RegistryError
from s2s.core.registry import Ref, Registry, gc, reindex, verify


def publish(reg: Registry, name: str, text: str, kind: str = "dataset", parents=(), config=None):
    with reg.publish(name, kind, config=config or {}, parents=parents) as out:
        (out.path / "data.txt").write_text(text)
        (out.path / "sub").mkdir()
        (out.path / "sub" / "meta.json").write_text(json.dumps({"text": text}))
        out.metrics["chars"] = len(text)
    return out.version


def flip_byte(path: Path) -> None:
    os.chmod(path, 0o644)
    data = bytearray(path.read_bytes())
    data[0] ^= 0xFF
    path.write_bytes(bytes(data))


# --- refs ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("text, expected", [
    ("telemetry", Ref("telemetry", alias="latest")),
    ("telemetry:v3", Ref("telemetry", version=3)),
    ("telemetry:best", Ref("telemetry", alias="best")),
    ("dyn-trans.c_2@sha256:0123abcd", Ref("dyn-trans.c_2", digest_prefix="0123abcd")),
])
def test_ref_parsing(text: str, expected: Ref) -> None:
    assert Ref.parse(text) == expected
    assert Ref.parse(str(expected)) == expected


@pytest.mark.parametrize("text", ["", "a:", "a:v0", "a:3", ":v1", "a@sha256:123", "a@md5:12345678", "a b", "-a"])
def test_malformed_refs_are_refused(text: str) -> None:
    with pytest.raises(RefError, match="ref"):
        Ref.parse(text)


def test_every_ref_form_resolves_to_the_same_version(registry: Registry) -> None:
    v1 = publish(registry, "telemetry", "first")
    v2 = publish(registry, "telemetry", "second")
    registry.alias(v1.ref, "golden")
    assert (v1.version, v2.version) == (1, 2)
    assert registry.resolve("telemetry").digest == v2.digest
    assert registry.resolve("telemetry:latest").digest == v2.digest
    assert registry.resolve("telemetry:v1").digest == v1.digest
    assert registry.resolve("telemetry:golden").digest == v1.digest
    assert registry.resolve(f"telemetry@sha256:{v1.digest[:8]}").digest == v1.digest


@pytest.mark.parametrize("ref, message", [
    ("nosuch:v9", "no artifact named 'nosuch'"),
    ("telemetry:v9", "telemetry has no version v9 (newest is v1)"),
    ("telemetry:best", "telemetry has no alias 'best'"),
    ("telemetry@sha256:ffffffff", "no version of telemetry has a digest starting ffffffff"),
])
def test_unresolvable_refs_say_why(registry: Registry, ref: str, message: str) -> None:
    publish(registry, "telemetry", "x")
    with pytest.raises(RefError, match=message.replace("(", r"\(").replace(")", r"\)")):
        registry.resolve(ref)


def test_wrong_kind_is_refused(registry: Registry) -> None:
    publish(registry, "pol", "weights", kind="policy")
    with pytest.raises(RefError, match=r"'pol' is a policy artifact \(pol:v1\), expected a dataset"):
        registry.get("pol", kind="dataset")


def test_newest_fitting_artifact_across_names(registry: Registry) -> None:
    publish(registry, "asphalt", "a", config={"surface": "asphalt"})
    publish(registry, "mixed", "m", config={"surface": "mixed"})
    publish(registry, "pol", "p", kind="policy")
    assert registry.newest("dataset").name == "mixed"
    assert registry.newest("dataset", where=lambda v: v.config["surface"] == "asphalt").name == "asphalt"
    assert registry.newest("dynamics") is None


# --- publishing -----------------------------------------------------------------------------------------


def test_published_version_is_complete(registry: Registry) -> None:
    parent = publish(registry, "telemetry", "raw")
    v = publish(registry, "dyn", "weights", kind="dynamics", parents=[parent], config={"lr": 0.001})
    got = registry.get("dyn")
    assert got.ref == "dyn:v1" and got.kind == "dynamics" and got.config == {"lr": 0.001}
    assert got.parents == (f"telemetry@sha256:{parent.digest}",)
    assert got.metrics == {"chars": 7} and got.code["package"]
    assert sorted(f.path for f in got.files) == ["data.txt", "sub/meta.json"]
    assert got.path("data.txt").read_text() == "weights"
    assert json.loads(got.path("sub/meta.json").read_text()) == {"text": "weights"}
    assert got.digest == v.digest and len(got.digest) == 64


def test_identical_content_and_config_returns_the_existing_version(registry: Registry) -> None:
    a = publish(registry, "telemetry", "same", config={"hours": 8})
    b = publish(registry, "telemetry", "same", config={"hours": 8})
    c = publish(registry, "telemetry", "same", config={"hours": 4})
    assert a.ref == b.ref == "telemetry:v1" and c.ref == "telemetry:v2"
    assert len(registry.list()) == 2


def test_an_exception_inside_publish_leaves_nothing(registry: Registry) -> None:
    with pytest.raises(RuntimeError, match="stage crashed"):
        with registry.publish("telemetry", "dataset") as out:
            (out.path / "half.bin").write_bytes(b"x" * 1000)
            raise RuntimeError("stage crashed")
    assert registry.list() == []
    assert list(registry.layout.tmp.iterdir()) == []
    assert list(registry.layout.objects.glob("*/*")) == []


def test_a_name_keeps_its_kind(registry: Registry) -> None:
    publish(registry, "telemetry", "x")
    with pytest.raises(RegistryError, match="'telemetry' is a dataset; cannot publish a policy"):
        publish(registry, "telemetry", "y", kind="policy")


@pytest.mark.parametrize("name", ["", "bad/name", "a:b", "x@y", ".hidden", "a" * 129])
def test_bad_names_are_refused(registry: Registry, name: str) -> None:
    with pytest.raises(RegistryError, match="artifact name"):
        publish(registry, name, "x")


def test_stored_files_are_read_only_and_shared_between_identical_files(registry: Registry) -> None:
    publish(registry, "a", "same")
    publish(registry, "b", "same")
    blobs = list(registry.layout.objects.glob("*/*"))
    assert len(blobs) == 2  # data.txt and meta.json, each stored once for both versions
    assert all(oct(b.stat().st_mode & 0o777) == "0o444" for b in blobs)


# --- integrity ------------------------------------------------------------------------------------------


def test_a_flipped_byte_is_detected(registry: Registry) -> None:
    v = publish(registry, "telemetry", "precious")
    flip_byte(registry.layout.blob(next(f.sha256 for f in v.files if f.path == "data.txt")))
    with pytest.raises(IntegrityError, match=r"artifact telemetry:v1: file 'data.txt' is corrupted"):
        Registry(registry.root).get("telemetry")
    checked, problems = verify(registry)
    assert checked == 1 and problems == ["telemetry:v1: file 'data.txt' is corrupted (sha256 mismatch)"]


def test_a_missing_blob_is_detected(registry: Registry) -> None:
    v = publish(registry, "telemetry", "precious")
    for f in v.files:
        registry.layout.blob(f.sha256).unlink()
    with pytest.raises(IntegrityError, match="missing from the object store"):
        Registry(registry.root).get("telemetry")


def test_a_damaged_view_is_rebuilt_from_the_verified_blob(registry: Registry) -> None:
    v = publish(registry, "telemetry", "precious")
    view_file = v.root / "data.txt"
    view_file.unlink()
    view_file.write_text("tampered")
    assert Registry(registry.root).get("telemetry").path("data.txt").read_text() == "precious"


# --- lineage, rm, gc ----------------------------------------------------------------------------------


def chain(reg: Registry):
    data = publish(reg, "telemetry", "raw")
    dyn = publish(reg, "dyn", "w", kind="dynamics", parents=[data])
    pol = publish(reg, "pol", "p", kind="policy", parents=[dyn])
    return data, dyn, pol


def test_lineage_shows_ancestors_and_descendants(registry: Registry) -> None:
    chain(registry)
    tree = registry.lineage("dyn")
    assert tree["ancestors"] == [{"ref": "telemetry:v1", "kind": "dataset", "parents": []}]
    assert tree["descendants"] == [{"ref": "pol:v1", "kind": "policy", "children": []}]
    assert registry.lineage("pol")["ancestors"][0]["parents"][0]["ref"] == "telemetry:v1"


def test_rm_refuses_a_parent_unless_forced(registry: Registry) -> None:
    data, dyn, _ = chain(registry)
    with pytest.raises(RegistryError, match="dyn:v1 is a parent of pol:v1"):
        registry.remove("dyn")
    registry.remove("dyn", force=True)
    assert [v.ref for v in registry.list()] == ["pol:v1", "telemetry:v1"]
    assert registry.lineage("pol")["ancestors"][0]["removed"] is True
    assert verify(registry)[1] == []


def test_rm_frees_blobs_only_when_unused(registry: Registry) -> None:
    publish(registry, "a", "shared")
    b = publish(registry, "b", "shared")
    registry.remove("a")
    assert all(registry.layout.blob(f.sha256).exists() for f in b.files)
    registry.remove("b")
    assert list(registry.layout.objects.glob("*/*")) == []


def test_gc_keeps_aliased_newest_and_ancestors(registry: Registry) -> None:
    old_data = publish(registry, "telemetry", "v1")  # ancestor of the newest policy: kept
    publish(registry, "telemetry", "v2")  # neither newest nor aliased nor an ancestor: removed
    publish(registry, "telemetry", "v3")  # newest: kept
    pinned = publish(registry, "pol", "p1", kind="policy")
    registry.alias(pinned.ref, "paper")  # aliased: kept
    publish(registry, "pol", "p2", kind="policy")  # removed: not newest, not aliased
    publish(registry, "pol", "p3", kind="policy", parents=[old_data])  # newest: kept

    plan = gc(registry)
    assert [v.ref for v in plan.versions] == ["pol:v2", "telemetry:v2"] and not plan.applied
    assert len(registry.list()) == 6  # dry run changed nothing
    applied = gc(registry, apply=True)
    assert [v.ref for v in applied.versions] == [v.ref for v in plan.versions]
    assert sorted(str(p) for p in applied.files) == sorted(str(p) for p in plan.files)
    assert [v.ref for v in registry.list()] == ["pol:v1", "pol:v3", "telemetry:v1", "telemetry:v3"]
    assert verify(registry)[1] == []
    assert gc(registry, apply=True).files == []  # idempotent


def test_gc_sweeps_dead_staging_but_not_live_staging(registry: Registry, monkeypatch) -> None:
    from s2s.core.registry import maintenance

    monkeypatch.setattr(maintenance, "TMP_GRACE_S", 0.0)
    publish(registry, "telemetry", "x")
    dead = registry.layout.tmp / "stage-dead"
    dead.mkdir()
    (dead / "partial.bin").write_bytes(b"x")
    with registry.publish("telemetry", "dataset") as live:
        (live.path / "data.txt").write_text("in flight")
        plan = gc(Registry(registry.root), apply=True)
        assert dead in plan.files and live.path.exists()
        assert not any(str(p).startswith(str(live.path)) for p in plan.files)
    assert live.version is not None and live.version.ref == "telemetry:v2"


# --- reindex ------------------------------------------------------------------------------------------


def test_reindex_rebuilds_the_index_from_files_alone(registry: Registry) -> None:
    _, _, pol = chain(registry)
    registry.alias(pol.ref, "best")
    before = [v.to_json() for v in registry.list()]
    registry.close()
    for suffix in ("", "-wal", "-shm"):
        Path(str(registry.layout.db) + suffix).unlink(missing_ok=True)
    fresh = Registry(registry.root)
    assert fresh.list() == []
    report = reindex(fresh)
    assert report.versions == 3 and report.aliases == 1 and report.skipped == []
    assert [v.to_json() for v in fresh.list()] == before
    assert fresh.lineage("pol")["ancestors"][0]["ref"] == "dyn:v1"


def test_reindex_sets_a_damaged_index_aside(registry: Registry) -> None:
    chain(registry)
    registry.close()
    registry.layout.db.write_bytes(b"this is not a database" * 100)
    for suffix in ("-wal", "-shm"):
        Path(str(registry.layout.db) + suffix).unlink(missing_ok=True)
    with pytest.raises(RegistryError, match="is damaged.*reindex"):
        Registry(registry.root).list()
    fresh = Registry(registry.root)
    assert reindex(fresh).versions == 3
    assert list(registry.root.glob("registry.db.damaged-*"))


def test_reading_an_unreadable_registry_folder_fails_clearly(tmp_path: Path) -> None:
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("x")
    with pytest.raises(RegistryError, match="is a file, not a folder"):
        Registry(not_a_dir).db()


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=80))
def test_any_ref_string_parses_or_raises_ref_error(text: str) -> None:
    try:
        ref = Ref.parse(text)
    except RefError as err:
        assert "\n" not in str(err)
    else:
        assert Ref.parse(str(ref)) == ref


# --- regressions from review ------------------------------------------------------------------------


def test_version_numbers_are_never_reused_and_names_keep_their_kind(registry: Registry) -> None:
    publish(registry, "x", "one")
    publish(registry, "x", "two")
    registry.remove("x:v2")
    assert publish(registry, "x", "three").ref == "x:v3"
    for v in registry.list(name="x"):
        registry.remove(v.ref)
    with pytest.raises(RefError, match="every version of x was removed"):
        registry.resolve("x")
    with pytest.raises(RegistryError, match="'x' is a dataset; cannot publish a policy"):
        publish(registry, "x", "p", kind="policy")


def test_a_kind_clash_is_refused_before_the_caller_does_any_work(registry: Registry) -> None:
    publish(registry, "x", "one")
    ran = False
    with pytest.raises(RegistryError, match="is a dataset"):
        with registry.publish("x", "policy"):
            ran = True
    assert not ran


def test_a_parent_removed_during_publish_refuses_the_child(registry: Registry) -> None:
    parent = publish(registry, "data", "raw")
    with pytest.raises(RegistryError, match="parent data@sha256:.* was removed while dyn was being made"):
        with registry.publish("dyn", "dynamics", parents=[parent]) as out:
            (out.path / "w").write_text("w")
            Registry(registry.root).remove("data")
    assert registry.list(name="dyn") == []


def test_configs_with_non_string_keys_stay_verifiable(registry: Registry) -> None:
    with registry.publish("m", "dataset", config={"bins": {2: "a", 10: "b"}, "t": (1, 2)}) as out:
        (out.path / "f").write_text("f")
    assert out.version.config == {"bins": {"2": "a", "10": "b"}, "t": [1, 2]}
    assert verify(registry) == (1, [])
    assert reindex(registry).skipped == []


def test_file_names_that_are_not_utf8_are_refused_before_storing(registry: Registry) -> None:
    with pytest.raises(RegistryError, match="not valid UTF-8"):
        with registry.publish("bad", "dataset") as out:
            (out.path / os.fsdecode(b"caf\xe9.txt")).write_text("x")
    assert list(registry.layout.objects.glob("*/*")) == []


@pytest.mark.parametrize("alias", ["v0", "v01", "latest", "best\n", "9lives"])
def test_aliases_that_refs_could_not_name_are_refused(registry: Registry, alias: str) -> None:
    publish(registry, "x", "one")
    with pytest.raises(RegistryError, match="alias"):
        registry.alias("x", alias)


@pytest.mark.parametrize("text", ["k:v1\nx", "k:v99999999999999999999", "k@sha256:0123abcd\n0"])
def test_refs_with_embedded_junk_or_huge_numbers_are_refused(text: str) -> None:
    with pytest.raises(RefError):
        Ref.parse(text)


def test_names_with_a_trailing_newline_are_refused(registry: Registry) -> None:
    with pytest.raises(RegistryError, match="artifact name"):
        publish(registry, "abc\n", "x")


def test_errors_on_a_mistyped_registry_create_nothing(tmp_path: Path) -> None:
    typo = Registry(tmp_path / "no-such-registry")
    for action in (lambda: typo.remove("x"), lambda: typo.alias("x", "best"), lambda: reindex(typo)):
        with pytest.raises((RefError, RegistryError)):
            action()
    assert not typo.root.exists()


def test_gc_on_an_index_without_schema_does_not_hang(registry: Registry) -> None:
    registry.layout.create()
    registry.layout.db.touch()  # what a publish killed before its first commit can leave
    assert gc(Registry(registry.root), apply=True).versions == []


def test_reindex_leaves_a_healthy_index_in_place(registry: Registry) -> None:
    chain(registry)
    assert reindex(registry).versions == 3
    assert not list(registry.root.glob("registry.db.damaged-*"))


def test_verify_repair_rewrites_lost_manifest_and_alias_files(registry: Registry) -> None:
    v = publish(registry, "x", "one")
    registry.alias(v.ref, "best")
    registry.layout.manifest(v.digest).unlink()
    registry.layout.alias_file("x", "best").write_text("0" * 64)
    checked, problems = verify(registry)
    assert len(problems) == 2 and "--repair" in problems[-1]
    assert verify(registry, repair=True) == (1, [])
    assert verify(registry) == (1, [])


def test_copying_a_folder_does_not_copy_its_permissions(registry: Registry, tmp_path: Path) -> None:
    src = tmp_path / "src" / "sub"
    src.mkdir(parents=True)
    (src / "f.txt").write_text("f")
    src.chmod(0o555)
    try:
        v = registry.add(tmp_path / "src", "folder", "dataset")
    finally:
        src.chmod(0o755)
    assert [f.path for f in v.files] == ["sub/f.txt"]
    assert list(registry.layout.tmp.iterdir()) == []


def test_a_fresh_checkout_ships_nothing_in_its_default_registry_folder() -> None:
    """`make demo` publishes into ./registry: a tracked file there (a README, say) made a fresh clone's
    folder a stranger's, which s2s rightly refuses to adopt, and the demo failed at its first stage."""
    import subprocess

    from tests.conftest import REPO

    tracked = subprocess.run(["git", "ls-files", "registry"], cwd=REPO, capture_output=True, text=True)
    if tracked.returncode != 0:
        pytest.skip("not a git checkout")
    assert tracked.stdout.strip() == ""
