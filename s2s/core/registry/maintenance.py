"""Registry upkeep: verify stored bytes, collect garbage, rebuild the index from files."""

from __future__ import annotations

import json
import os
import sqlite3
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from s2s.core.errors import IntegrityError, RegistryError
from s2s.core.registry import db
from s2s.core.registry.files import file_lock, list_entries
from s2s.core.registry.manifest import (
    SHA256_RE, FileEntry, Version, canonical_json, check_record, parent_digest, pretty_json,
)
from s2s.core.registry.refs import ARTIFACT_KINDS, Ref
from s2s.core.registry.store import Registry

# Scratch files younger than this are left alone by gc: their writer may still be using them.
TMP_GRACE_S = 60.0


def verify(reg: Registry, ref: Ref | str | None = None, repair: bool = False) -> tuple[int, list[str]]:
    """Re-hash every file of one version (or all); check manifest and alias files against the index.

    ``repair`` rewrites missing or stale manifest and alias files from the index (stored bytes that are
    missing or corrupted cannot be repaired). Returns the number of versions checked and one line per
    problem that remains.
    """
    versions = [reg.resolve(ref)] if ref is not None else reg.list()
    problems: list[str] = []
    for version in versions:
        problems += _record_problems(reg, version, repair)
        problems += [f"{version.ref}: file {entry.path!r} {why}"
                     for entry in version.files if (why := reg.blob_problem(entry))]
    if ref is None:
        indexed = {v.digest for v in versions}
        problems += [line for path, _ in list_entries(reg.layout.manifests)
                     if path.stem not in indexed and (line := _stray_manifest_problem(reg, path))]
    return len(versions), problems


def _stray_manifest_problem(reg: Registry, path: Path) -> str | None:
    """Why a manifest file outside the index could never be served (reindex would skip it), or None."""
    try:
        _checked_manifest(reg, path)
    except (OSError, ValueError, RecursionError, IntegrityError, RegistryError) as err:
        return f"manifests/{path.name}: {err}"
    return None


def _checked_manifest(reg: Registry, path: Path) -> dict[str, Any]:
    """A manifest file's record, refused unless well-formed, of a known kind and named by its digest."""
    try:
        document = json.loads(reg.layout.read(path).decode("utf-8"))
    except RecursionError:
        raise IntegrityError(f"manifest {path}: nested too deeply") from None
    record = check_record(document, str(path))
    if record["digest"] != path.stem or path.suffix != ".json":
        raise IntegrityError(f"manifest {path}: misnamed (its digest is {record['digest'][:12]})")
    if record["manifest"]["kind"] not in ARTIFACT_KINDS:
        raise IntegrityError(f"manifest {path}: kind {record['manifest']['kind']!r} is unknown")
    return record


def _record_problems(reg: Registry, version: Version, repair: bool) -> list[str]:
    problems = []
    path = reg.layout.manifest(version.digest)
    try:
        record = _checked_manifest(reg, path)
        if canonical_json(record) != canonical_json(version.record()):
            problems.append(f"{version.ref}: manifest file {path.name} disagrees with the index")
    except FileNotFoundError:
        problems.append(f"{version.ref}: manifest file {path.name} is missing")
    except (OSError, ValueError, IntegrityError, RegistryError) as err:
        problems.append(f"{version.ref}: manifest file {path.name} is damaged ({err})")
    for alias in version.aliases:
        alias_path = reg.layout.alias_file(version.name, alias)
        try:
            ok = reg.layout.read(alias_path).decode("utf-8").strip() == version.digest
        except (OSError, UnicodeDecodeError, RegistryError):
            ok = False
        if not ok:
            problems.append(f"{version.ref}: alias file refs/{version.name}/{alias} disagrees with the index")
    if problems and repair:
        reg.require_writable("verify --repair")
        reg.layout.write(path, pretty_json(version.record()))
        for alias in version.aliases:
            reg.layout.write(reg.layout.alias_file(version.name, alias), version.digest.encode())
        return []
    if problems:
        problems[-1] += " (`s2s registry verify --repair` rewrites it from the index)"
    return problems


@dataclass
class GcPlan:
    """What ``gc`` removes: versions outside the keep set, then unreferenced files."""

    versions: list[Version] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    freed_bytes: int = 0
    applied: bool = False

    def to_json(self) -> dict[str, Any]:
        return {"applied": self.applied, "versions": [v.ref for v in self.versions],
                "files": [str(p) for p in self.files], "bytes": self.freed_bytes}


def gc(reg: Registry, keep_last: int = 1, apply: bool = False) -> GcPlan:
    """Plan (and with ``apply``, carry out) garbage collection.

    Kept: every aliased version, the newest ``keep_last`` versions of each name, and every ancestor of a
    kept version. Removed: the other versions, then blobs, views, manifests and alias files nothing refers
    to, and scratch files in ``tmp/`` whose writer is gone. Dry run unless ``apply``.
    """
    if not reg.exists():
        return GcPlan(applied=apply)
    if apply:
        reg.require_writable("gc --yes")
    conn = reg.db()
    # Exclusive: no publisher is between blob and commit, no alias or rm is changing the keep set.
    with file_lock(reg.layout.gc_lock):
        doomed = _outside_keep_set(reg.list(), keep_last)
        # Files are judged as if the doomed versions were already gone, so a dry run lists the same.
        orphans = _orphans(reg, gone={v.digest for v in doomed})
        plan = GcPlan(versions=doomed, files=orphans, freed_bytes=sum(map(_size, orphans)), applied=apply)
        if apply:
            reg.check_deletable(doomed, orphans)  # every path first: a refusal leaves everything in place
            with db.transaction(conn):
                reg.delete_rows(doomed)
            for path in orphans:
                reg.layout.remove(path)
    return plan


def _outside_keep_set(versions: list[Version], keep_last: int) -> list[Version]:
    by_digest = {v.digest: v for v in versions}
    keep: set[str] = set()
    count: dict[str, int] = {}
    for v in sorted(versions, key=lambda v: (v.name, -v.version)):
        count[v.name] = count.get(v.name, 0) + 1
        if count[v.name] <= keep_last or v.aliases:
            keep.add(v.digest)
    stack = list(keep)
    while stack:  # ancestors of what is kept are kept
        for parent in by_digest[stack.pop()].parents:
            digest = parent_digest(parent)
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
    live_aliases = {(name, alias) for name, alias, digest in conn.execute(
        "SELECT a.name, l.alias, v.digest FROM alias l JOIN artifact a ON a.id = l.artifact_id "
        "JOIN version v ON v.id = l.version_id") if digest not in gone}
    layout = reg.layout
    out = [p for p in _two_levels(layout.objects) if p.parent.name + p.name not in live_blobs]
    out += [p for p, _ in list_entries(layout.manifests) if p.suffix != ".json" or p.stem not in live_digests]
    out += [p for p, _ in list_entries(layout.views) if p.name not in live_digests]
    out += [p for p in _two_levels(layout.refs) if (p.parent.name, p.name) not in live_aliases]
    scratch = [p for p, _ in list_entries(layout.tmp)]
    links = [p for p in out + scratch if p.is_symlink()]
    if links:  # not s2s's: someone planted it, and a link is never followed (nor opened to test a lock)
        raise RegistryError(f"registry {reg.root}: {links[0].relative_to(reg.root)} is a symlink; gc refuses to "
                            "run on a registry holding links (inspect and remove them by hand)")
    out += [p for p in scratch if _dead_scratch(p)]
    return sorted(out)


def _two_levels(folder: Path) -> list[Path]:
    """Entries of the real sub-folders of ``folder`` (``objects/sha256/ab/cdef…``, ``refs/name/alias``); an
    entry that is not a real folder at the first level (a planted file or link) is listed itself."""
    out = []
    for path, is_dir in list_entries(folder):
        out += [p for p, _ in list_entries(path)] if is_dir else [path]
    return out


def _dead_scratch(path: Path) -> bool:
    try:
        if time.time() - path.lstat().st_mtime < TMP_GRACE_S:
            return False
    except FileNotFoundError:  # its writer finished meanwhile
        return False
    if path.name.startswith("stage-"):
        lock = path if path.suffix == ".lock" else path.with_name(path.name + ".lock")
        if lock.exists():
            with file_lock(lock, blocking=False) as acquired:
                return acquired  # a live publisher holds its staging lock
    return True


def _size(path: Path) -> int:
    """Bytes freed by deleting ``path`` (hard links to blobs that stay free nothing)."""
    try:
        if path.is_dir():
            return sum(p.lstat().st_size for p in path.rglob("*") if p.is_file() and p.stat().st_nlink == 1)
        return path.lstat().st_size
    except FileNotFoundError:
        return 0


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
    Names whose every version was removed are forgotten (their kind and numbering with them).
    """
    if not reg.layout.manifests.is_dir():
        raise RegistryError(f"registry {reg.root}: has no manifests folder; nothing to rebuild from")
    report = ReindexReport()
    reg.require_writable("reindex")
    _set_aside_if_damaged(reg)
    conn = reg.db()
    # Files are read under the exclusive lock inside the transaction: nothing can publish meanwhile.
    with file_lock(reg.layout.gc_lock), db.transaction(conn):
        records = _read_manifests(reg, report)
        for table in ("alias", "edge", "file", "version", "artifact"):
            conn.execute(f"DELETE FROM {table}")
        for name, group in _by_name(records, report).items():
            numbered = _numbered(group, report, reg)
            conn.execute("INSERT INTO artifact (name, kind, next_vnum) VALUES (?, ?, ?)",
                         (name, group[0]["manifest"]["kind"], max(r["version"] for r in numbered) + 1))
            artifact_id = conn.execute("SELECT id FROM artifact WHERE name = ?", (name,)).fetchone()[0]
            for record in numbered:
                reg.insert(conn, artifact_id, record)
                report.versions += 1
        for alias_file in _two_levels(reg.layout.refs):
            try:
                digest = reg.layout.read(alias_file).decode("utf-8").strip()
                if alias_file.parent == reg.layout.refs or not SHA256_RE.fullmatch(digest):
                    raise ValueError("not a digest inside refs/<name>/")
                reg.layout.alias_file(alias_file.parent.name, alias_file.name)  # a valid name and alias
            except (OSError, UnicodeDecodeError, ValueError, RegistryError) as err:
                report.skipped.append(f"refs/{alias_file.parent.name}/{alias_file.name}: unreadable ({err})")
                continue
            cur = conn.execute(
                "INSERT OR REPLACE INTO alias (artifact_id, alias, version_id) SELECT v.artifact_id, ?, v.id "
                "FROM version v JOIN artifact a ON a.id = v.artifact_id WHERE v.digest = ? AND a.name = ?",
                (alias_file.name, digest, alias_file.parent.name))
            report.aliases += cur.rowcount
    return report


def _set_aside_if_damaged(reg: Registry) -> None:
    """Move a corrupt index (and its WAL) aside; a healthy or merely unreadable one is left alone."""
    if not reg.layout.db.exists():
        return
    try:
        probe = sqlite3.connect(f"file:{reg.layout.db}?mode=ro", uri=True)
        try:
            ok = probe.execute("PRAGMA quick_check").fetchone()[0] == "ok"
        finally:
            probe.close()
    except sqlite3.OperationalError as err:
        raise RegistryError(f"registry index {reg.layout.db}: cannot be read ({err})") from None
    except sqlite3.DatabaseError:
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
    for path, _ in list_entries(reg.layout.manifests):
        try:
            record = _checked_manifest(reg, path)
        except (OSError, ValueError, IntegrityError, RegistryError) as err:
            report.skipped.append(f"{path.name}: {err}")
            continue
        missing = [f["path"] for f in record["manifest"]["files"]
                   if reg.blob_problem(FileEntry(**f)) == "is missing from the object store"]
        if missing:
            report.skipped.append(f"{path.name}: missing blobs for {missing}")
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
    clashes, out = [], []
    for record in sorted(group, key=lambda r: (r["version"], r["created"])):
        (clashes if record["version"] in taken else out).append(record)
        taken.add(record["version"])
    for record in clashes:
        old = record["version"]
        record = {**record, "version": max(taken) + 1}
        taken.add(record["version"])
        reg.layout.write(reg.layout.manifest(record["digest"]), pretty_json(record))
        report.renumbered.append(f"{record['manifest']['name']}: v{old} → v{record['version']}")
        out.append(record)
    return out
