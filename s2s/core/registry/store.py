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
import errno
import json
import os
import sqlite3
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from s2s.core import strict_json
from s2s.core.errors import IntegrityError, RefError, RegistryError
from s2s.core.provenance import code_version
from s2s.core.signals import held_interrupts
from s2s.core.registry import db
from s2s.core.registry.files import (
    FORMAT, MARKER, MARKER_PART, RegistryTree, build_view, copy_into, ensure_dir, file_lock, hash_file, place_blob,
    staged_files, view_is_whole,
)
from s2s.core.registry.manifest import (
    FileEntry, Version, canonical_json, check_record, digest_of, make_manifest, parent_digest, pretty_json,
)
from s2s.core.registry.refs import LATEST, NAME_RE, Ref, check_alias, check_kind, check_name, digest_ref

ParentLike = Version | Ref | str
PUBLISHED: list[str] = []  # refs this process published, in order (an interrupted command names them)
NO_SPACE = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)  # full disk, quota, file-size limit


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
        if not str(root).strip():
            raise RegistryError("registry path is empty; name a folder (default: ./registry)")
        try:
            self.root = Path(root).expanduser().absolute()
        except RuntimeError as err:  # "~nosuchuser/…"
            raise RegistryError(f"registry {root}: {err}") from None
        self.layout = RegistryTree(self.root)
        self._conn: sqlite3.Connection | None = None
        self._verified: set[str] = set()
        self._stamps: dict[str, dict[str, Any]] = {}  # kind → metadata every publish of that kind carries

    # --- connection ---------------------------------------------------------------------------------

    def exists(self) -> bool:
        """Whether an index exists here (reading a registry that was never written to sees it empty)."""
        self.check_folder()
        return self.layout.db.exists()

    def check_folder(self) -> None:
        """Refuse a path that is not a registry s2s may use: a file, an unreadable folder, a folder holding
        something else (no marker; s2s never adopts and garbage-collects a stranger's folder), a marker of
        another format, or a registry whose own folders are symlinks."""
        if not self.root.exists():
            return
        if not self.root.is_dir():
            raise RegistryError(f"registry {self.root}: is a file, not a folder")
        if not os.access(self.root, os.R_OK | os.X_OK):
            raise RegistryError(f"registry {self.root}: folder is not readable")
        self.layout.check_folders()
        if self.layout.marker.exists():
            self._check_marker()
        elif any(not p.name.startswith(MARKER_PART) for p in self.root.iterdir()) and not self._is_unmarked_registry():
            raise RegistryError(f"registry {self.root}: this folder is not an s2s registry (it has files but no "
                                f"{MARKER}); name an empty or new folder")

    def _check_marker(self) -> None:
        try:
            found = json.loads(self.layout.read(self.layout.marker)).get("format")
        except (OSError, ValueError, AttributeError) as err:
            raise RegistryError(f"registry {self.root}: {MARKER} is unreadable ({err})") from None
        if found != FORMAT:
            raise RegistryError(f"registry {self.root}: {MARKER} says format {found!r}; this s2s reads {FORMAT}")

    def _is_unmarked_registry(self) -> bool:
        """A registry written before the marker existed: an index and a manifests folder (marked on its
        next write)."""
        return self.layout.db.is_file() and self.layout.manifests.is_dir()

    def db(self) -> sqlite3.Connection:
        """The index connection, creating the registry on first use (read-only when the folder cannot be
        written: reading a mounted snapshot or an archive writes nothing)."""
        if self._conn is None:
            self.check_folder()
            if self.read_only:
                self._conn = db.connect_read_only(self.layout.db)
            else:
                self.layout.create()
                self._conn = db.connect(self.layout.db, self.layout.init_lock)
        return self._conn

    @property
    def read_only(self) -> bool:
        """An existing registry this process may not write to."""
        return self.layout.db.is_file() and not os.access(self.root, os.W_OK)

    def require_writable(self, what: str) -> None:
        if self.read_only:
            raise RegistryError(f"registry {self.root}: is read-only; {what} needs to write to it")

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def _rows(self, sql: str, args: Iterable[Any] = ()) -> list[tuple[Any, ...]]:
        if self._conn is None and not self.exists():
            return []
        return self.db().execute(sql, tuple(args)).fetchall()

    # --- reading ------------------------------------------------------------------------------------

    def resolve(self, ref: Ref | str, kind: str | None = None) -> Version:
        """The version a ref names (no file hashing); ``kind`` refuses a version of another kind."""
        parsed = ref if isinstance(ref, Ref) else Ref.parse(ref)
        base = _SELECT + " WHERE a.name = ?"
        if parsed.version is not None:
            rows = self._rows(base + " AND v.vnum = ?", (parsed.name, parsed.version))
        elif parsed.digest_prefix is not None:
            rows = self._rows(base + " AND v.digest LIKE ?", (parsed.name, parsed.digest_prefix + "%"))
        elif parsed.alias == LATEST:
            rows = self._rows(base + " ORDER BY v.vnum DESC LIMIT 1", (parsed.name,))
        else:
            rows = self._rows(_SELECT + " JOIN alias l ON l.version_id = v.id WHERE a.name = ? AND l.alias = ?",
                              (parsed.name, parsed.alias))
        if not rows:
            raise RefError(self._why_unresolved(parsed, str(ref)))
        if len(rows) > 1:
            raise RefError(f"ref {str(ref)!r}: digest prefix matches {len(rows)} versions; give more digits")
        version = self._versions(rows)[0]
        if kind is not None and version.kind != kind:
            raise RefError(f"ref {str(ref)!r} is a {version.kind} artifact ({version.ref}), expected a {kind}")
        return version

    def get(self, ref: Ref | str, kind: str | None = None, verify: bool = True) -> Version:
        """Resolve a ref and make its files readable under ``version.root``, checking every sha256."""
        version = self.resolve(ref, kind)
        if verify:
            self._check(version)
        else:
            self._ensure_view(version)
        return version

    def _check(self, version: Version) -> None:
        """Every file of ``version`` hashed (once per process) and its view whole; IntegrityError if not."""
        if version.digest not in self._verified:
            for entry in version.files:
                problem = self.blob_problem(entry)
                if problem:
                    raise IntegrityError(f"artifact {version.ref}: file {entry.path!r} {problem}; "
                                         "run `s2s registry verify`")
            self._verified.add(version.digest)
        self._ensure_view(version)

    def list(self, kind: str | None = None, name: str | None = None) -> list[Version]:
        """Every version, by name then version number."""
        sql, args = _SELECT + " WHERE 1=1", []
        if kind is not None:
            sql, args = sql + " AND a.kind = ?", [*args, kind]
        if name is not None:
            sql, args = sql + " AND a.name = ?", [*args, name]
        return self._versions(self._rows(sql + " ORDER BY a.name, v.vnum", args))

    def newest(self, kind: str, where: Callable[[Version], bool] | None = None) -> Version | None:
        """The most recently created version of ``kind`` (across names) that ``where`` accepts."""
        rows = self._rows(_SELECT + " WHERE a.kind = ? ORDER BY v.created DESC, v.id DESC", (kind,))
        return next((v for v in self._versions(rows) if where is None or where(v)), None)

    def input(self, ref: str, kind: str, missing: str, where: Callable[[Version], bool] | None = None) -> Version:
        """A stage's input: ``ref`` resolved and verified, or, when ``ref`` is empty, the newest version of
        ``kind`` that ``where`` accepts; ``missing`` tells the user what to do when there is none."""
        if ref:
            return self.get(ref, kind=kind)
        newest = self.newest(kind, where)
        if newest is None:
            raise RefError(f"registry {self.root} holds no {missing}")
        return self.get(newest.ref, kind=kind)

    def by_digest(self, digest: str) -> Version | None:
        rows = self._rows(_SELECT + " WHERE v.digest = ?", (digest,))
        return self._versions(rows)[0] if rows else None

    def children(self, version: Version) -> list[Version]:
        rows = self._rows(_SELECT + " JOIN edge e ON e.child_id = v.id WHERE e.parent_digest = ? ORDER BY v.created",
                          (version.digest,))
        return self._versions(rows)

    def lineage(self, ref: Ref | str) -> dict[str, Any]:
        """``{ref, kind, ancestors: [tree], descendants: [tree]}``; removed parents are marked."""
        version = self.resolve(ref)
        return {"ref": version.ref, "kind": version.kind, "ancestors": self._ancestor_tree(version, set()),
                "descendants": self._descendant_tree(version, set())}

    def blob_problem(self, entry: FileEntry) -> str | None:
        """Why a stored file is not what its version recorded ("is missing", "is corrupted …"), or None."""
        try:
            found = hash_file(self.layout.inside(self.layout.blob(entry.sha256)))
        except FileNotFoundError:
            return "is missing from the object store"
        except RegistryError:
            return "is behind a symlink in the object store"
        except OSError as err:
            return "is not a regular file in the object store" if err.errno in (errno.ELOOP, errno.EINVAL) \
                else f"cannot be read ({err.strerror})"
        return None if found == (entry.sha256, entry.size) else "is corrupted (sha256 mismatch)"

    # --- writing ------------------------------------------------------------------------------------

    def run_folder(self, key: str) -> Path:
        """A folder for the resumable state of one stage run (``runs/<key>``), created on demand. A run
        that publishes removes it with :meth:`finish_run`."""
        folder = self._run_path(key)
        ensure_dir(folder)
        return folder

    def finish_run(self, key: str) -> None:
        self.layout.remove(self._run_path(key))

    def run_file(self, key: str, name: str) -> Path:
        """A file of a run's folder, created on demand: refused if it is there as anything but a regular
        file (a planted link would be written through or read from)."""
        path = self.run_folder(key) / name
        if path.is_symlink() or (path.exists() and not path.is_file()):
            raise RegistryError(f"registry {self.root}: runs/{key}/{name} is not a regular file; refusing to "
                                "use it (delete it to start the run afresh)")
        return path

    def _run_path(self, key: str) -> Path:
        if not NAME_RE.fullmatch(key):
            raise RegistryError(f"run key {key!r} is not a plain folder name")
        path = self.layout.inside(self.layout.runs / key)
        if path.is_symlink() or (path.exists() and not path.is_dir()):
            raise RegistryError(f"registry {self.root}: runs/{key} is not a real folder; refusing to use it")
        return path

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
        self.check_publishable(name, kind)
        parent_refs = [self._parent_ref(p) for p in parents]
        self.require_writable(f"publishing {name}")
        self.db()
        stage_id = uuid.uuid4().hex
        folder = self.layout.tmp / f"stage-{stage_id}"
        lock = self.layout.tmp / f"stage-{stage_id}.lock"
        # The staging lock is held for the whole block: gc skips staging folders whose owner is alive.
        with file_lock(lock):
            folder.mkdir()
            staging = Staging(folder, dict(metrics or {}), {**self._stamps.get(kind, {}), **(metadata or {})})
            try:
                yield staging
            except BaseException as err:
                with held_interrupts():
                    self._discard(folder, lock)
                _raise_out_of_space(err, self.root, name)
                raise
            # An interrupt during the commit waits for it and the cleanup, then acts: the version is either
            # published (and said so) or not, and no staging lock is left behind.
            with held_interrupts():
                try:
                    staging.version = self._commit(staging, name, kind, config or {}, parent_refs)
                    PUBLISHED.append(staging.version.ref)
                except BaseException as err:
                    _raise_out_of_space(err, self.root, name)
                    raise
                finally:
                    self._discard(folder, lock)

    def _discard(self, folder: Path, lock: Path) -> None:
        self.layout.remove(folder)
        self.layout.remove(lock)

    def check_publishable(self, name: str, kind: str) -> str:
        """Refuse, before a stage does any work, a name it could not publish under: malformed, or already
        an artifact of another kind."""
        check_name(name)
        check_kind(kind)
        self._check_kind_of(name, kind)
        return name

    @contextlib.contextmanager
    def stamped(self, kind: str, **metadata: Any) -> Iterator[None]:
        """Within the block, every version of ``kind`` published through this object also carries
        ``metadata`` — committed in the same transaction as its files, so a finished step is recognisable
        even if the process dies right after (``s2s reproduce`` keys its steps this way)."""
        previous = self._stamps.get(kind)
        self._stamps[kind] = {**(previous or {}), **metadata}
        try:
            yield
        finally:
            if previous is None:
                self._stamps.pop(kind)
            else:
                self._stamps[kind] = previous

    def add(self, path: Path | str, name: str, kind: str, parents: Iterable[ParentLike] = (),
            metadata: dict[str, Any] | None = None) -> Version:
        """Publish an existing file or folder (copied; the original is left alone)."""
        src = Path(path)
        if not src.exists():
            raise RegistryError(f"{src}: no such file or folder")
        if not (src.is_file() or src.is_dir()):
            raise RegistryError(f"{src}: is not a regular file or a folder (a FIFO, socket or device)")
        if not os.access(src, os.R_OK):
            raise RegistryError(f"{src}: is not readable")
        with self.publish(name, kind, parents=parents,
                          metadata={"source": str(src.absolute()), **(metadata or {})}) as out:
            try:
                copy_into(src, out.path)
            except OSError as err:
                raise RegistryError(f"{src}: cannot be copied ({err})") from None
        assert out.version is not None
        return out.version

    def alias(self, ref: Ref | str, alias: str) -> Version:
        """Point ``name:<alias>`` at the version ``ref`` names (moving it if it pointed elsewhere)."""
        check_alias(alias)
        target = self.resolve(ref)  # a bad ref fails here, before anything is created
        self.require_writable("an alias")
        conn = self.db()
        with file_lock(self.layout.gc_lock, shared=True), db.transaction(conn):
            if self.by_digest(target.digest) is None:
                raise RegistryError(f"{target.ref} was removed meanwhile")
            conn.execute("INSERT OR REPLACE INTO alias (artifact_id, alias, version_id) "
                         "SELECT artifact_id, ?, id FROM version WHERE digest = ?", (alias, target.digest))
            # Written last inside the transaction: a kill before COMMIT leaves the file ahead of the index,
            # which `verify` reports and `verify --repair` puts back.
            self.layout.write(self.layout.alias_file(target.name, alias), target.digest.encode())
        found = self.by_digest(target.digest)
        assert found is not None
        return found

    def remove(self, ref: Ref | str, force: bool = False) -> Version:
        """Delete one version; refused while another version lists it as a parent unless ``force``."""
        target = self.resolve(ref)
        self.require_writable("rm")
        conn = self.db()
        with file_lock(self.layout.gc_lock):  # exclusive: no publisher is placing blobs meanwhile
            with db.transaction(conn):
                version = self.by_digest(target.digest)
                if version is None:
                    raise RegistryError(f"{target.ref} was removed meanwhile")
                children = self.children(version)
                if children and not force:
                    raise RegistryError(f"{version.ref} is a parent of {', '.join(c.ref for c in children)}; "
                                        "remove those first or pass --force")
                self.check_deletable([version])  # every path first: a refusal leaves everything in place
                self.delete_rows([version])
            self.delete_unreferenced_files([version])
        return version

    # --- shared with maintenance ----------------------------------------------------------------------

    def check_deletable(self, versions: list[Version], paths: Iterable[Path] = ()) -> None:
        """Refuse (RegistryError) before anything is deleted if a file removing ``versions`` (or ``paths``)
        would touch lies behind a symlink."""
        for version in versions:
            for path in (self.layout.manifest(version.digest), self.layout.view(version.digest),
                         *(self.layout.alias_file(version.name, a) for a in version.aliases),
                         *(self.layout.blob(f.sha256) for f in version.files)):
                self.layout.inside(path)
        for path in paths:
            self.layout.inside(path)

    def delete_rows(self, versions: list[Version]) -> None:
        """Inside the caller's transaction: drop the versions' rows, then their manifest and alias files.

        The artifact row stays, so a name keeps its kind and never reuses a version number. Files go last
        before COMMIT: a kill in between leaves a row without its manifest, which `verify --repair` rewrites.
        """
        conn = self.db()
        for version in versions:
            conn.execute("DELETE FROM version WHERE digest = ?", (version.digest,))
        for version in versions:
            self.layout.remove(self.layout.manifest(version.digest))
            for alias in version.aliases:
                self.layout.remove(self.layout.alias_file(version.name, alias))

    def delete_unreferenced_files(self, versions: list[Version]) -> None:
        """After their rows are gone (exclusive gc lock held): views, and blobs no other version uses."""
        conn = self.db()
        for version in versions:
            self.layout.remove(self.layout.view(version.digest))
            for entry in version.files:
                if conn.execute("SELECT 1 FROM file WHERE sha256 = ? LIMIT 1", (entry.sha256,)).fetchone() is None:
                    self.layout.remove(self.layout.blob(entry.sha256))

    @staticmethod
    def insert(conn: sqlite3.Connection, artifact_id: int, record: dict[str, Any]) -> None:
        """Rows of one version (shared by publish and reindex)."""
        cur = conn.execute(
            "INSERT INTO version (artifact_id, vnum, digest, created, record) VALUES (?, ?, ?, ?, ?)",
            (artifact_id, record["version"], record["digest"], record["created"], canonical_json(record).decode()),
        )
        manifest = record["manifest"]
        conn.executemany("INSERT INTO file (version_id, path, sha256, size) VALUES (?, ?, ?, ?)",
                         [(cur.lastrowid, f["path"], f["sha256"], f["size"]) for f in manifest["files"]])
        conn.executemany("INSERT INTO edge (child_id, parent_digest) VALUES (?, ?)",
                         [(cur.lastrowid, parent_digest(p)) for p in manifest["parents"]])

    # --- internals ----------------------------------------------------------------------------------

    def _commit(self, staging: Staging, name: str, kind: str, config: dict[str, Any],
                parent_refs: list[str]) -> Version:
        config = _json_ready("config", config)
        metrics = _json_ready("metrics", staging.metrics)
        metadata = _json_ready("metadata", staging.metadata)
        files = staged_files(staging.path)  # refuses bad names before any blob is stored
        # Shared lock from the first blob to the commit: gc (exclusive) never sweeps a blob in between.
        with file_lock(self.layout.gc_lock, shared=True):
            entries = [FileEntry(rel, *reversed(place_blob(path, self.layout))) for rel, path in files]
            manifest = make_manifest(name, kind, entries, config, parent_refs)
            digest = digest_of(manifest)
            view = build_view(self.layout, digest, [(e.path, e.sha256) for e in entries])
            conn = self.db()
            with db.transaction(conn):
                existing = self.by_digest(digest)
                if existing is not None:
                    return existing  # identical content and config: the existing version
                gone = [p for p in parent_refs if self.by_digest(parent_digest(p)) is None]
                if gone:
                    raise RegistryError(f"parent {gone[0].partition('@')[0]}@sha256:{parent_digest(gone[0])[:12]} "
                                        f"was removed while {name} was being made; nothing was published")
                artifact_id, vnum = self._claim_version(name, kind)
                record = {"digest": digest, "manifest": manifest, "version": vnum, "created": _now(),
                          "code": code_version(), "metrics": metrics, "metadata": metadata}
                self.insert(conn, artifact_id, record)
                self.layout.write(self.layout.manifest(digest), pretty_json(record))
        self._verified.add(digest)  # its files were hashed on their way into the store
        return Version.from_record(record, root=view, checker=self._check)

    def _claim_version(self, name: str, kind: str) -> tuple[int, int]:
        """Inside a transaction: the artifact's id and the next version number (consumed)."""
        conn = self.db()
        conn.execute("INSERT OR IGNORE INTO artifact (name, kind) VALUES (?, ?)", (name, kind))
        artifact_id, existing, vnum = conn.execute(
            "SELECT id, kind, next_vnum FROM artifact WHERE name = ?", (name,)).fetchone()
        if existing != kind:
            raise RegistryError(f"artifact {name!r} is a {existing}; cannot publish a {kind} under that name")
        conn.execute("UPDATE artifact SET next_vnum = ? WHERE id = ?", (vnum + 1, artifact_id))
        return artifact_id, vnum

    def _check_kind_of(self, name: str, kind: str) -> None:
        rows = self._rows("SELECT kind FROM artifact WHERE name = ?", (name,))
        if rows and rows[0][0] != kind:
            raise RegistryError(f"artifact {name!r} is a {rows[0][0]}; cannot publish a {kind} under that name")

    def _versions(self, rows: list[tuple[Any, ...]]) -> list[Version]:
        """Versions from ``(id, record)`` rows, with their aliases (one query for all)."""
        ids = [row[0] for row in rows]
        aliases: dict[int, list[str]] = {}
        for start in range(0, len(ids), 500):
            chunk = ids[start:start + 500]
            for version_id, alias in self.db().execute(
                    f"SELECT version_id, alias FROM alias WHERE version_id IN ({','.join('?' * len(chunk))}) "
                    "ORDER BY alias", chunk):
                aliases.setdefault(version_id, []).append(alias)
        out = []
        for version_id, record_json in rows:
            try:  # the index is untrusted too: a row must hash to the digest it claims
                record = check_record(json.loads(record_json), f"index row {version_id}")
                out.append(Version.from_record(record, aliases=tuple(aliases.get(version_id, ())),
                                               root=self.layout.view(record["digest"]), checker=self._check))
            except (ValueError, KeyError, TypeError, RecursionError, IntegrityError) as err:
                raise IntegrityError(f"registry index {self.layout.db}: version row {version_id} is malformed "
                                     f"({err}); run `s2s registry reindex`") from None
        return out

    def _parent_ref(self, parent: ParentLike) -> str:
        version = parent if isinstance(parent, Version) else self.resolve(parent)
        return digest_ref(version.name, version.digest)

    def _ensure_view(self, version: Version) -> None:
        """Rebuild the view if it is missing or one of its files no longer is its blob."""
        files = [(f.path, f.sha256) for f in version.files]
        if not view_is_whole(self.layout, self.layout.view(version.digest), files):
            self.require_writable(f"rebuilding the missing or damaged view of {version.ref}")
            build_view(self.layout, version.digest, files)

    def _why_unresolved(self, ref: Ref, text: str) -> str:
        if not self._rows("SELECT 1 FROM artifact WHERE name = ?", (ref.name,)):
            return f"ref {text!r}: no artifact named {ref.name!r} in registry {self.root}"
        newest = self._rows("SELECT MAX(v.vnum) FROM version v JOIN artifact a ON a.id = v.artifact_id "
                            "WHERE a.name = ?", (ref.name,))[0][0]
        if newest is None:
            return f"ref {text!r}: every version of {ref.name} was removed"
        if ref.version is not None:
            return f"ref {text!r}: {ref.name} has no version v{ref.version} (newest is v{newest})"
        if ref.digest_prefix is not None:
            return f"ref {text!r}: no version of {ref.name} has a digest starting {ref.digest_prefix}"
        return f"ref {text!r}: {ref.name} has no alias {ref.alias!r}"

    def _ancestor_tree(self, version: Version, seen: set[str]) -> list[dict[str, Any]]:
        tree = []
        for parent in version.parents:
            found = self.by_digest(parent_digest(parent))
            if found is None:
                name, _, digest = parent.partition("@sha256:")
                tree.append({"ref": f"{name}@sha256:{digest[:12]}", "kind": None, "removed": True, "parents": []})
            else:
                deeper = [] if found.digest in seen else self._ancestor_tree(found, seen | {found.digest})
                tree.append({"ref": found.ref, "kind": found.kind, "parents": deeper})
        return tree

    def _descendant_tree(self, version: Version, seen: set[str]) -> list[dict[str, Any]]:
        return [{"ref": child.ref, "kind": child.kind,
                 "children": [] if child.digest in seen else self._descendant_tree(child, seen | {child.digest})}
                for child in self.children(version)]


_SELECT = "SELECT v.id, v.record FROM version v JOIN artifact a ON a.id = v.artifact_id"


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="microseconds").replace("+00:00", "Z")


def _json_ready(what: str, value: Any) -> dict[str, Any]:
    """The value as JSON will read it back (string keys, lists), so digests survive a round trip."""
    try:
        return json.loads(canonical_json(strict_json.finite(value)))  # NaN and infinities become null
    except (TypeError, ValueError) as err:
        raise RegistryError(f"artifact {what} is not JSON-serialisable: {err}") from None




def _raise_out_of_space(err: BaseException, root: Path, name: str) -> None:
    """A full disk, quota or file-size limit while publishing becomes one line saying nothing was published."""
    full = (isinstance(err, OSError) and err.errno in NO_SPACE) or \
        (isinstance(err, sqlite3.OperationalError) and "disk is full" in str(err))  # SQLite's SQLITE_FULL
    if full:
        raise RegistryError(f"registry {root}: no room to write while publishing {name} ({err}); "
                            "nothing was published") from None
