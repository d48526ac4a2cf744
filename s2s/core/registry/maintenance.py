"""Registry upkeep: verify stored bytes, collect garbage, rebuild the index from files."""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from s2s.core.errors import IntegrityError
from s2s.core.registry import db
from s2s.core.registry.files import file_lock, hash_file, remove_tree, write_atomic
from s2s.core.registry.manifest import Version, canonical_json, check_record
from s2s.core.registry.refs import Ref
from s2s.core.registry.store import Registry, _pretty

# Scratch files younger than this are left alone by gc: their writer may still be using them.
TMP_GRACE_S = 60.0


def verify(reg: Registry, ref: Ref | str | None = None) -> tuple[int, list[str]]:
    """Re-hash every file of one version (or all) and check each manifest file against the index.

    Returns the number of versions checked and one line per problem (empty when all is well).
    """
    versions = [reg.resolve(ref)] if ref is not None else reg.list()
    problems: list[str] = []
    for version in versions:
        problems += _manifest_problems(reg, version)
        for entry in version.files:
            blob = reg.layout.blob(entry.sha256)
            if not blob.exists():
                problems.append(f"{version.ref}: file {entry.path!r} is missing from the object store")
            elif hash_file(blob) != (entry.sha256, entry.size):
                problems.append(f"{version.ref}: file {entry.path!r} is corrupted (sha256 mismatch)")
    return len(versions), problems


def _manifest_problems(reg: Registry, version: Version) -> list[str]:
    path = reg.layout.manifest(version.digest)
    try:
        record = check_record(json.loads(path.read_text("utf-8")), str(path))
    except FileNotFoundError:
        return [f"{version.ref}: manifest file {path.name} is missing (`s2s registry gc --yes` rewrites it)"]
    except (ValueError, IntegrityError) as err:
        return [f"{version.ref}: manifest file {path.name} is damaged ({err})"]
    if canonical_json(record) != canonical_json(version.record()):
        return [f"{version.ref}: manifest file {path.name} disagrees with the index"]
    return []


@dataclass
class GcPlan:
    """What ``gc`` removes: versions outside the keep set, then unreferenced files."""

    versions: list[Version] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    bytes: int = 0
    applied: bool = False

    def to_json(self) -> dict[str, Any]:
        return {"applied": self.applied, "versions": [v.ref for v in self.versions],
                "files": [str(p) for p in self.files], "bytes": self.bytes}


def gc(reg: Registry, keep_last: int = 1, apply: bool = False) -> GcPlan:
    """Plan (and with ``apply``, carry out) garbage collection.

    Kept: every aliased version, the newest ``keep_last`` versions of each name, and every ancestor of a
    kept version. Removed: the other versions, then blobs, views, manifests and alias files nothing refers
    to, and scratch files in ``tmp/`` whose writer is gone. Dry run unless ``apply``.
    """
    if not reg.exists():
        return GcPlan(applied=apply)
    with file_lock(reg.layout.gc_lock):  # exclusive: publishers are not between blob and commit
        doomed = _outside_keep_set(reg.list(), keep_last)
        # Files are judged as if the doomed versions were already gone, so a dry run lists the same.
        orphans = _orphans(reg, gone={v.digest for v in doomed})
        plan = GcPlan(versions=doomed, files=orphans, bytes=sum(map(_size, orphans)), applied=apply)
        if apply:
            with db.transaction(reg.db()):
                for version in doomed:
                    reg._delete_rows(version)
            for path in orphans:
                remove_tree(path)
            _rewrite_missing_manifests(reg)
    return plan


def _outside_keep_set(versions: list[Version], keep_last: int) -> list[Version]:
    by_digest = {v.digest: v for v in versions}
    keep: set[str] = set()
    newest_first = sorted(versions, key=lambda v: (v.name, -v.version))
    count: dict[str, int] = {}
    for v in newest_first:
        count[v.name] = count.get(v.name, 0) + 1
        if count[v.name] <= keep_last or v.aliases:
            keep.add(v.digest)
    stack = list(keep)
    while stack:  # ancestors of what is kept are kept
        for parent in by_digest[stack.pop()].parents:
            digest = parent.rpartition(":")[2]
            if digest in by_digest and digest not in keep:
                keep.add(digest)
                stack.append(digest)
    return [v for v in versions if v.digest not in keep]


def _orphans(reg: Registry, gone: set[str]) -> list[Path]:
    """Files no committed version outside ``gone`` refers to."""
    conn = reg.db()
    live_digests = {r[0] for r in conn.execute("SELECT digest FROM version")} - gone
    live_blobs = {sha for digest, sha in conn.execute(
        "SELECT v.digest, f.sha256 FROM file f JOIN version v ON v.id = f.version_id") if digest not in gone}
    live_aliases = {(r[0], r[1]) for r in conn.execute(
        "SELECT a.name, l.alias FROM alias l JOIN artifact a ON a.id = l.artifact_id")}
    layout = reg.layout
    out = [p for p in layout.objects.glob("*/*") if p.parent.name + p.name not in live_blobs]
    out += [p for p in layout.manifests.glob("*.json") if p.stem not in live_digests]
    out += [p for p in layout.views.iterdir() if p.name not in live_digests]
    out += [p for p in layout.refs.glob("*/*") if (p.parent.name, p.name) not in live_aliases]
    out += [p for p in layout.tmp.iterdir() if _dead_scratch(p)]
    return sorted(out)


def _dead_scratch(path: Path) -> bool:
    if time.time() - path.lstat().st_mtime < TMP_GRACE_S:
        return False
    if path.name.startswith("stage-"):
        lock = path if path.suffix == ".lock" else path.with_name(path.name + ".lock")
        if lock.exists():
            with file_lock(lock, blocking=False) as acquired:
                return acquired  # a live publisher holds its staging lock
    return True


def _rewrite_missing_manifests(reg: Registry) -> None:
    """A version whose manifest file was lost gets it back from the index row."""
    for version in reg.list():
        path = reg.layout.manifest(version.digest)
        if not path.exists():
            write_atomic(path, _pretty(version.record()), reg.layout.tmp)


def _size(path: Path) -> int:
    if path.is_dir():
        return sum(p.lstat().st_size for p in path.rglob("*") if p.is_file() and os.stat(p).st_nlink == 1)
    return path.lstat().st_size


@dataclass
class ReindexReport:
    versions: int = 0
    aliases: int = 0
    skipped: list[str] = field(default_factory=list)
    renumbered: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"versions": self.versions, "aliases": self.aliases, "skipped": self.skipped,
                "renumbered": self.renumbered}


def reindex(reg: Registry) -> ReindexReport:
    """Rebuild the SQLite index from ``manifests/`` and ``refs/`` alone, in one transaction.

    A damaged index file is moved aside first. Versions keep their numbers; if two manifests claim the same
    number (possible only after a crash mid-publish), the later-created one is renumbered after the newest.
    """
    report = ReindexReport()
    _set_aside_if_damaged(reg)
    records = _read_manifests(reg, report)
    conn = reg.db()
    with file_lock(reg.layout.gc_lock), db.transaction(conn):
        for table in ("alias", "edge", "file", "version", "artifact"):
            conn.execute(f"DELETE FROM {table}")
        for name, group in _by_name(records, report).items():
            conn.execute("INSERT INTO artifact (name, kind) VALUES (?, ?)", (name, group[0]["manifest"]["kind"]))
            artifact_id = conn.execute("SELECT id FROM artifact WHERE name = ?", (name,)).fetchone()[0]
            for record in _numbered(group, report, reg):
                reg._insert(conn, artifact_id, record)
                report.versions += 1
        for alias_file in sorted(reg.layout.refs.glob("*/*")):
            digest = alias_file.read_text("utf-8").strip()
            cur = conn.execute(
                "INSERT OR REPLACE INTO alias (artifact_id, alias, version_id) SELECT v.artifact_id, ?, v.id "
                "FROM version v JOIN artifact a ON a.id = v.artifact_id WHERE v.digest = ? AND a.name = ?",
                (alias_file.name, digest, alias_file.parent.name))
            report.aliases += cur.rowcount
    return report


def _set_aside_if_damaged(reg: Registry) -> None:
    if not reg.exists():
        return
    try:
        ok = reg.db().execute("PRAGMA quick_check").fetchone()[0] == "ok"
    except Exception:  # noqa: BLE001 — any failure to read the index means it must be rebuilt
        ok = False
    if ok:
        return
    reg.close()
    stamp = time.strftime("%Y%m%dT%H%M%S")
    for suffix in ("", "-wal", "-shm"):
        src = reg.layout.db.with_name(reg.layout.db.name + suffix)
        if src.exists():
            os.replace(src, src.with_name(f"{src.name}.damaged-{stamp}"))


def _read_manifests(reg: Registry, report: ReindexReport) -> list[dict[str, Any]]:
    records = []
    for path in sorted(reg.layout.manifests.glob("*.json")):
        try:
            record = check_record(json.loads(path.read_text("utf-8")), str(path))
        except (ValueError, IntegrityError) as err:
            report.skipped.append(f"{path.name}: {err}")
            continue
        missing = [f["path"] for f in record["manifest"]["files"] if not reg.layout.blob(f["sha256"]).exists()]
        if record["digest"] != path.stem or missing:
            report.skipped.append(f"{path.name}: " + (f"missing blobs for {missing}" if missing else "misnamed"))
            continue
        records.append(record)
    return records


def _by_name(records: list[dict[str, Any]], report: ReindexReport) -> dict[str, list[dict[str, Any]]]:
    groups: dict[str, list[dict[str, Any]]] = {}
    for record in sorted(records, key=lambda r: r["created"]):
        name = record["manifest"]["name"]
        group = groups.setdefault(name, [])
        if group and group[0]["manifest"]["kind"] != record["manifest"]["kind"]:
            report.skipped.append(f"{record['digest'][:12]}: {name} is already a {group[0]['manifest']['kind']}")
            continue
        group.append(record)
    return groups


def _numbered(group: list[dict[str, Any]], report: ReindexReport, reg: Registry) -> list[dict[str, Any]]:
    """Keep recorded version numbers; a duplicate number (later-created) moves after the newest."""
    taken: set[int] = set()
    clashes = []
    out = []
    for record in sorted(group, key=lambda r: (r["version"], r["created"])):
        if record["version"] in taken:
            clashes.append(record)
        else:
            taken.add(record["version"])
            out.append(record)
    for record in clashes:
        old = record["version"]
        record = {**record, "version": max(taken) + 1}
        taken.add(record["version"])
        write_atomic(reg.layout.manifest(record["digest"]), _pretty(record), reg.layout.tmp)
        report.renumbered.append(f"{record['manifest']['name']}: v{old} → v{record['version']}")
        out.append(record)
    return out
