"""The registry API the stages use: resolve refs, read verified versions, publish atomically.

    reg = Registry("registry")
    data = reg.get("telemetry", kind="dataset")           # newest version, files verified
    with reg.publish("dyn-trans", "dynamics", config=cfg.to_dict(), parents=[data]) as out:
        torch.save(model.state_dict(), out.path / "model.pt")
        out.metrics["ssde_m"] = 0.007
    print(out.version.ref)                                  # dyn-trans:v1

``publish`` yields a staging folder inside the registry; on a clean exit its files move into the object
store and the version is recorded in one short transaction. An exception, a kill or a crash before that
commit leaves no version behind (only garbage that ``gc`` sweeps).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import sqlite3
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from s2s.core.errors import IntegrityError, RefError, RegistryError
from s2s.core.provenance import code_version
from s2s.core.registry import db
from s2s.core.registry.files import (
    Layout, build_view, file_lock, hash_file, place_blob, remove_tree, staged_files, write_atomic,
)
from s2s.core.registry.manifest import FileEntry, Version, canonical_json, digest_of, make_manifest
from s2s.core.registry.refs import LATEST, Ref, check_alias, check_kind, check_name, digest_ref

ParentLike = Version | Ref | str


@dataclass
class Staging:
    """What ``publish`` yields: write files under ``path``; fill ``metrics`` / ``metadata`` as you go."""

    path: Path
    metrics: dict[str, Any] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)
    version: Version | None = None  # set once the version is committed


class Registry:
    """An embedded artifact registry in one folder (layout in :mod:`s2s.core.registry.files`)."""

    def __init__(self, root: Path | str):
        self.root = Path(root).expanduser().absolute()
        self.layout = Layout(self.root)
        self._conn: sqlite3.Connection | None = None
        self._verified: set[str] = set()

    # --- connection ---------------------------------------------------------------------------------

    def exists(self) -> bool:
        return self.layout.db.exists()

    def db(self) -> sqlite3.Connection:
        """The index connection, creating the registry on first use."""
        if self._conn is None:
            if self.root.exists() and not self.root.is_dir():
                raise RegistryError(f"registry {self.root}: is not a folder")
            if self.root.exists() and not os.access(self.root, os.R_OK | os.X_OK):
                raise RegistryError(f"registry {self.root}: folder is not readable")
            self.layout.create()
            self._conn = db.connect(self.layout.db, self.layout.gc_lock)
        return self._conn

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def _rows(self, sql: str, args: Iterable[Any] = ()) -> list[sqlite3.Row]:
        if self._conn is None and not self.exists():
            if self.root.exists() and not os.access(self.root, os.R_OK | os.X_OK):
                raise RegistryError(f"registry {self.root}: folder is not readable")
            return []  # reading a registry that was never written to: it is empty
        return self.db().execute(sql, tuple(args)).fetchall()

    # --- reading ------------------------------------------------------------------------------------

    def resolve(self, ref: Ref | str, kind: str | None = None) -> Version:
        """The version a ref names (no file hashing); ``kind`` refuses a version of another kind."""
        parsed = ref if isinstance(ref, Ref) else Ref.parse(ref)
        base = "SELECT v.id, v.record FROM version v JOIN artifact a ON a.id = v.artifact_id WHERE a.name = ?"
        if parsed.version is not None:
            rows = self._rows(base + " AND v.vnum = ?", (parsed.name, parsed.version))
        elif parsed.digest_prefix is not None:
            rows = self._rows(base + " AND v.digest LIKE ?", (parsed.name, parsed.digest_prefix + "%"))
        elif parsed.alias == LATEST:
            rows = self._rows(base + " ORDER BY v.vnum DESC LIMIT 1", (parsed.name,))
        else:
            rows = self._rows(
                "SELECT v.id, v.record FROM alias l JOIN version v ON v.id = l.version_id "
                "JOIN artifact a ON a.id = l.artifact_id WHERE a.name = ? AND l.alias = ?",
                (parsed.name, parsed.alias),
            )
        if not rows:
            raise RefError(self._why_unresolved(parsed, str(ref)))
        if len(rows) > 1:
            raise RefError(f"ref {str(ref)!r}: digest prefix matches {len(rows)} versions; give more digits")
        version = self._version(rows[0])
        if kind is not None and version.kind != kind:
            raise RefError(f"ref {str(ref)!r} is a {version.kind} artifact ({version.ref}), expected a {kind}")
        return version

    def get(self, ref: Ref | str, kind: str | None = None, verify: bool = True) -> Version:
        """Resolve a ref and make its files readable under ``version.root``, checking every sha256."""
        version = self.resolve(ref, kind)
        if verify and version.digest not in self._verified:
            for entry in version.files:
                self._check_blob(version, entry)
            self._verified.add(version.digest)
        self._ensure_view(version)
        return version

    def list(self, kind: str | None = None, name: str | None = None) -> list[Version]:
        """Every version, by name then version number."""
        sql = "SELECT v.id, v.record FROM version v JOIN artifact a ON a.id = v.artifact_id WHERE 1=1"
        args: list[Any] = []
        if kind is not None:
            sql, args = sql + " AND a.kind = ?", [*args, kind]
        if name is not None:
            sql, args = sql + " AND a.name = ?", [*args, name]
        return [self._version(row) for row in self._rows(sql + " ORDER BY a.name, v.vnum", args)]

    def newest(self, kind: str, where: Callable[[Version], bool] | None = None) -> Version | None:
        """The most recently created version of ``kind`` (across names) that ``where`` accepts."""
        rows = self._rows(
            "SELECT v.id, v.record FROM version v JOIN artifact a ON a.id = v.artifact_id "
            "WHERE a.kind = ? ORDER BY v.created DESC, v.id DESC", (kind,),
        )
        for row in rows:
            version = self._version(row)
            if where is None or where(version):
                return version
        return None

    def by_digest(self, digest: str) -> Version | None:
        rows = self._rows("SELECT id, record FROM version WHERE digest = ?", (digest,))
        return self._version(rows[0]) if rows else None

    def children(self, version: Version) -> list[Version]:
        rows = self._rows(
            "SELECT v.id, v.record FROM edge e JOIN version v ON v.id = e.child_id "
            "WHERE e.parent_digest = ? ORDER BY v.created", (version.digest,),
        )
        return [self._version(row) for row in rows]

    def lineage(self, ref: Ref | str) -> dict[str, Any]:
        """``{ref, kind, ancestors: [tree], descendants: [tree]}``; removed parents are marked."""
        version = self.resolve(ref)
        return {
            "ref": version.ref, "kind": version.kind,
            "ancestors": self._ancestor_tree(version, set()),
            "descendants": self._descendant_tree(version, set()),
        }

    # --- writing ------------------------------------------------------------------------------------

    @contextlib.contextmanager
    def publish(
        self,
        name: str,
        kind: str,
        *,
        config: dict[str, Any] | None = None,
        parents: Iterable[ParentLike] = (),
        metrics: dict[str, Any] | None = None,
        metadata: dict[str, Any] | None = None,
    ) -> Iterator[Staging]:
        """Stage files for a new version of ``name``; committed only if the block exits cleanly."""
        check_name(name)
        check_kind(kind)
        parent_refs = [self._parent_ref(p) for p in parents]
        self.db()
        stage_id = uuid.uuid4().hex
        folder = self.layout.tmp / f"stage-{stage_id}"
        lock = self.layout.tmp / f"stage-{stage_id}.lock"
        # The staging lock is held for the whole block: gc skips staging folders whose owner is alive.
        with file_lock(lock):
            folder.mkdir()
            staging = Staging(folder, dict(metrics or {}), dict(metadata or {}))
            try:
                yield staging
                staging.version = self._commit(staging, name, kind, dict(config or {}), parent_refs)
            finally:
                remove_tree(folder)
                lock.unlink(missing_ok=True)

    def add(self, path: Path | str, name: str, kind: str, parents: Iterable[ParentLike] = (),
            metadata: dict[str, Any] | None = None) -> Version:
        """Publish an existing file or folder (copied; the original is left alone)."""
        src = Path(path)
        if not src.exists():
            raise RegistryError(f"{src}: no such file or folder")
        with self.publish(name, kind, parents=parents, metadata={"source": str(src.absolute()), **(metadata or {})}) as out:
            try:
                if src.is_dir():
                    shutil.copytree(src, out.path, dirs_exist_ok=True)
                else:
                    shutil.copy2(src, out.path / src.name)
            except OSError as err:
                raise RegistryError(f"{src}: cannot be read ({err.strerror})") from None
        assert out.version is not None
        return out.version

    def alias(self, ref: Ref | str, alias: str) -> Version:
        """Point ``name:<alias>`` at the version ``ref`` names (moving it if it pointed elsewhere)."""
        check_alias(alias)
        conn = self.db()
        with db.transaction(conn):
            version = self.resolve(ref)
            conn.execute(
                "INSERT OR REPLACE INTO alias (artifact_id, alias, version_id) "
                "SELECT artifact_id, ?, id FROM version WHERE digest = ?", (alias, version.digest),
            )
            write_atomic(self.layout.alias_file(version.name, alias), version.digest.encode(), self.layout.tmp)
        return self.resolve(ref)

    def remove(self, ref: Ref | str, force: bool = False) -> Version:
        """Delete one version; refused while another version lists it as a parent unless ``force``."""
        conn = self.db()
        with file_lock(self.layout.gc_lock):  # exclusive: no publisher is placing blobs meanwhile
            with db.transaction(conn):
                version = self.resolve(ref)
                children = self.children(version)
                if children and not force:
                    raise RegistryError(
                        f"{version.ref} is a parent of {', '.join(c.ref for c in children)}; "
                        "remove those first or pass --force"
                    )
                self._delete_rows(version)
            self._delete_files([version])
        return version

    # --- internals ----------------------------------------------------------------------------------

    def _commit(self, staging: Staging, name: str, kind: str, config: dict[str, Any],
                parent_refs: list[str]) -> Version:
        _check_json("config", config)
        _check_json("metrics", staging.metrics)
        _check_json("metadata", staging.metadata)
        # Shared lock from the first blob to the commit: gc (exclusive) never sweeps a blob in between.
        with file_lock(self.layout.gc_lock, shared=True):
            entries = []
            for relpath, path in staged_files(staging.path):
                sha, size = place_blob(path, self.layout)
                entries.append(FileEntry(relpath, size, sha))
            manifest = make_manifest(name, kind, entries, config, parent_refs)
            digest = digest_of(manifest)
            view = build_view(self.layout, digest, [(e.path, e.sha256) for e in entries])
            conn = self.db()
            with db.transaction(conn):
                artifact_id = self._artifact_id(name, kind)
                row = conn.execute("SELECT id, record FROM version WHERE digest = ?", (digest,)).fetchone()
                if row is not None:
                    return self._version(row)  # identical content and config: the existing version
                vnum = conn.execute(
                    "SELECT COALESCE(MAX(vnum), 0) + 1 FROM version WHERE artifact_id = ?", (artifact_id,)
                ).fetchone()[0]
                record = {
                    "digest": digest, "manifest": manifest, "version": vnum, "created": _now(),
                    "code": code_version(), "metrics": staging.metrics, "metadata": staging.metadata,
                }
                write_atomic(self.layout.manifest(digest), _pretty(record), self.layout.tmp)
                self._insert(conn, artifact_id, record)
        return Version.from_record(record, root=view)

    @staticmethod
    def _insert(conn: sqlite3.Connection, artifact_id: int, record: dict[str, Any]) -> None:
        """Rows of one version (shared by publish and reindex)."""
        cur = conn.execute(
            "INSERT INTO version (artifact_id, vnum, digest, created, record) VALUES (?, ?, ?, ?, ?)",
            (artifact_id, record["version"], record["digest"], record["created"],
             canonical_json(record).decode()),
        )
        version_id = cur.lastrowid
        manifest = record["manifest"]
        conn.executemany(
            "INSERT INTO file (version_id, path, sha256, size) VALUES (?, ?, ?, ?)",
            [(version_id, f["path"], f["sha256"], f["size"]) for f in manifest["files"]],
        )
        conn.executemany(
            "INSERT INTO edge (child_id, parent_digest) VALUES (?, ?)",
            [(version_id, p.rpartition(":")[2]) for p in manifest["parents"]],
        )

    def _artifact_id(self, name: str, kind: str) -> int:
        conn = self.db()
        conn.execute("INSERT OR IGNORE INTO artifact (name, kind) VALUES (?, ?)", (name, kind))
        artifact_id, existing = conn.execute("SELECT id, kind FROM artifact WHERE name = ?", (name,)).fetchone()
        if existing != kind:
            raise RegistryError(f"artifact {name!r} is a {existing}; cannot publish a {kind} under that name")
        return artifact_id

    def _delete_rows(self, version: Version) -> None:
        """Delete a version's rows (inside the caller's transaction), and its artifact if now empty."""
        conn = self.db()
        artifact_id = conn.execute("SELECT artifact_id FROM version WHERE digest = ?", (version.digest,)).fetchone()[0]
        conn.execute("DELETE FROM version WHERE digest = ?", (version.digest,))
        if conn.execute("SELECT 1 FROM version WHERE artifact_id = ? LIMIT 1", (artifact_id,)).fetchone() is None:
            conn.execute("DELETE FROM alias WHERE artifact_id = ?", (artifact_id,))
            conn.execute("DELETE FROM artifact WHERE id = ?", (artifact_id,))

    def _delete_files(self, versions: list[Version]) -> None:
        """After their rows are gone: manifests, alias files, views, and blobs no other version uses.

        The caller holds the exclusive gc lock.
        """
        conn = self.db()
        for version in versions:
            self.layout.manifest(version.digest).unlink(missing_ok=True)
            for alias in version.aliases:
                self.layout.alias_file(version.name, alias).unlink(missing_ok=True)
            remove_tree(self.layout.view(version.digest))
            for entry in version.files:
                if conn.execute("SELECT 1 FROM file WHERE sha256 = ? LIMIT 1", (entry.sha256,)).fetchone() is None:
                    self.layout.blob(entry.sha256).unlink(missing_ok=True)

    def _version(self, row: sqlite3.Row | tuple[Any, ...]) -> Version:
        version_id, record_json = row[0], row[1]
        aliases = tuple(r[0] for r in self.db().execute(
            "SELECT alias FROM alias WHERE version_id = ? ORDER BY alias", (version_id,)))
        record = json.loads(record_json)
        return Version.from_record(record, aliases=aliases, root=self.layout.view(record["digest"]))

    def _parent_ref(self, parent: ParentLike) -> str:
        version = parent if isinstance(parent, Version) else self.resolve(parent)
        return digest_ref(version.name, version.digest)

    def _check_blob(self, version: Version, entry: FileEntry) -> None:
        blob = self.layout.blob(entry.sha256)
        if not blob.exists():
            raise IntegrityError(f"artifact {version.ref}: file {entry.path!r} is missing from the object store")
        sha, size = hash_file(blob)
        if sha != entry.sha256 or size != entry.size:
            raise IntegrityError(
                f"artifact {version.ref}: file {entry.path!r} is corrupted (sha256 mismatch); "
                "run `s2s registry verify`"
            )

    def _ensure_view(self, version: Version) -> None:
        """Rebuild the view if it is missing or one of its files no longer is the verified blob."""
        view = self.layout.view(version.digest)
        stale = not view.is_dir() or any(not _same_content(view / f.path, self.layout.blob(f.sha256))
                                         for f in version.files)
        if stale:
            remove_tree(view)
            build_view(self.layout, version.digest, [(f.path, f.sha256) for f in version.files])

    def _why_unresolved(self, ref: Ref, text: str) -> str:
        names = self._rows("SELECT 1 FROM artifact WHERE name = ?", (ref.name,))
        if not names:
            return f"ref {text!r}: no artifact named {ref.name!r} in registry {self.root}"
        newest = self._rows(
            "SELECT MAX(v.vnum) FROM version v JOIN artifact a ON a.id = v.artifact_id WHERE a.name = ?",
            (ref.name,))[0][0]
        if ref.version is not None:
            return f"ref {text!r}: {ref.name} has no version v{ref.version} (newest is v{newest})"
        if ref.digest_prefix is not None:
            return f"ref {text!r}: no version of {ref.name} has a digest starting {ref.digest_prefix}"
        return f"ref {text!r}: {ref.name} has no alias {ref.alias!r}"

    def _ancestor_tree(self, version: Version, seen: set[str]) -> list[dict[str, Any]]:
        tree = []
        for parent in version.parents:
            name, _, digest = parent.partition("@sha256:")
            found = self.by_digest(digest)
            if found is None:
                tree.append({"ref": f"{name}@sha256:{digest[:12]}", "kind": None, "removed": True, "parents": []})
            elif found.digest in seen:
                tree.append({"ref": found.ref, "kind": found.kind, "parents": []})
            else:
                tree.append({"ref": found.ref, "kind": found.kind,
                             "parents": self._ancestor_tree(found, seen | {found.digest})})
        return tree

    def _descendant_tree(self, version: Version, seen: set[str]) -> list[dict[str, Any]]:
        return [
            {"ref": child.ref, "kind": child.kind,
             "children": [] if child.digest in seen else self._descendant_tree(child, seen | {child.digest})}
            for child in self.children(version)
        ]


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="microseconds").replace("+00:00", "Z")


def _pretty(record: dict[str, Any]) -> bytes:
    return (json.dumps(record, indent=1, sort_keys=True, ensure_ascii=False) + "\n").encode("utf-8")


def _check_json(what: str, value: Any) -> None:
    try:
        canonical_json(value)
    except (TypeError, ValueError) as err:
        raise RegistryError(f"artifact {what} is not JSON-serialisable: {err}") from None


def _same_content(view_file: Path, blob: Path) -> bool:
    try:
        return os.path.samefile(view_file, blob) or hash_file(view_file) == hash_file(blob)
    except OSError:
        return False
