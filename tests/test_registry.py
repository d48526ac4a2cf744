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
    with pytest.raises(ZeroDivisionError):
        with registry.publish("telemetry", "dataset") as out:
            (out.path / "half.bin").write_bytes(b"x" * 1000)
            1 / 0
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
    with pytest.raises(RegistryError, match="cannot be opened.*reindex"):
        Registry(registry.root).list()
    fresh = Registry(registry.root)
    assert reindex(fresh).versions == 3
    assert list(registry.root.glob("registry.db.damaged-*"))


def test_reading_an_unreadable_registry_folder_fails_clearly(tmp_path: Path) -> None:
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("x")
    with pytest.raises(RegistryError, match="is not a folder"):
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
