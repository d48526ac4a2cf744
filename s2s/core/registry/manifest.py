"""What a version is: its canonical manifest, its digest and the record stored beside it.

The *manifest* holds what defines a version's content — schema, name, kind, files, resolved config and
parents — and its sha256 over canonical JSON is the version's *digest*: publishing the same content and
config twice yields the same digest, so the registry returns the existing version. The *record* adds what
describes a publication without defining it (version number, creation time, code version, metrics, free
metadata). Both live in ``manifests/<digest>.json``, so the index can be rebuilt from files alone.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from collections.abc import Callable
from pathlib import Path, PurePosixPath
from typing import Any

from s2s.core.errors import IntegrityError
from s2s.core.registry.refs import KIND_RE, NAME_RE

SCHEMA = 1
SHA256_RE = re.compile(r"[0-9a-f]{64}")
PARENT_RE = re.compile(rf"({NAME_RE.pattern})@sha256:[0-9a-f]{{64}}")
MAX_PATH_CHARS = 1024
MAX_NAME_BYTES = 255  # one path component, as filesystems allow
INT64_MAX = 2**63 - 1  # what the SQLite index holds


def canonical_json(obj: Any) -> bytes:
    """Deterministic JSON: sorted keys, no whitespace, UTF-8."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False).encode("utf-8")


@dataclass(frozen=True)
class FileEntry:
    """One file of a version: its path relative to the version's root, size in bytes and sha256."""

    path: str
    size: int
    sha256: str

    def to_dict(self) -> dict[str, Any]:
        return {"path": self.path, "size": self.size, "sha256": self.sha256}


def make_manifest(
    name: str, kind: str, files: list[FileEntry], config: dict[str, Any], parents: list[str]
) -> dict[str, Any]:
    """The digested part of a version; ``parents`` are ``name@sha256:<digest>`` refs."""
    return {
        "schema": SCHEMA,
        "name": name,
        "kind": kind,
        "files": [f.to_dict() for f in sorted(files, key=lambda f: f.path)],
        "config": config,
        "parents": sorted(set(parents)),
    }


def digest_of(manifest: dict[str, Any]) -> str:
    return hashlib.sha256(canonical_json(manifest)).hexdigest()


def parent_digest(parent_ref: str) -> str:
    """The digest inside a recorded parent ref ``name@sha256:<digest>``."""
    return parent_ref.rpartition(":")[2]


def pretty_json(record: dict[str, Any]) -> bytes:
    """How a record is written to ``manifests/<digest>.json`` (indented for people; digests use canonical JSON)."""
    return (json.dumps(record, indent=1, sort_keys=True, ensure_ascii=False, allow_nan=False) + "\n").encode("utf-8")


@dataclass(frozen=True)
class Version:
    """One published version, as read from the registry. ``root`` holds its files by relative path."""

    name: str
    kind: str
    version: int
    digest: str
    created: str
    files: tuple[FileEntry, ...]
    config: dict[str, Any]
    parents: tuple[str, ...]
    metrics: dict[str, Any] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)
    code: dict[str, Any] = field(default_factory=dict)
    aliases: tuple[str, ...] = ()
    root: Path = Path()
    # Set by the registry that read this version: checks the stored bytes (once per process) and the view
    # before any file is handed out, so no reader can take a file that was not verified.
    checker: Callable[[Version], None] | None = field(default=None, compare=False, repr=False)

    @property
    def ref(self) -> str:
        return f"{self.name}:v{self.version}"

    @property
    def size(self) -> int:
        return sum(f.size for f in self.files)

    def path(self, relpath: str) -> Path:
        """Absolute path of one of the version's files; refuses a path the version does not hold."""
        if relpath not in {f.path for f in self.files}:
            raise IntegrityError(f"artifact {self.ref}: has no file {relpath!r}")
        if self.checker is not None:
            self.checker(self)
        return self.root / relpath

    def manifest(self) -> dict[str, Any]:
        return make_manifest(self.name, self.kind, list(self.files), self.config, list(self.parents))

    def record(self) -> dict[str, Any]:
        """The JSON written to ``manifests/<digest>.json`` (and kept in the index row)."""
        return {
            "digest": self.digest,
            "manifest": self.manifest(),
            "version": self.version,
            "created": self.created,
            "code": self.code,
            "metrics": self.metrics,
            "metadata": self.metadata,
        }

    @classmethod
    def from_record(cls, record: dict[str, Any], aliases: tuple[str, ...] = (), root: Path = Path(),
                    checker: Callable[[Version], None] | None = None) -> Version:
        """The version a record describes, once its structure is checked (:func:`check_structure`)."""
        check_structure(record)
        m = record["manifest"]
        return cls(
            name=m["name"], kind=m["kind"], version=int(record["version"]), digest=record["digest"],
            created=record["created"], files=tuple(FileEntry(**f) for f in m["files"]),
            config=m["config"], parents=tuple(m["parents"]), metrics=record.get("metrics", {}),
            metadata=record.get("metadata", {}), code=record.get("code", {}), aliases=aliases, root=root,
            checker=checker,
        )

    def summary(self) -> dict[str, Any]:
        """The JSON that ``s2s registry list --json`` prints per version."""
        return {
            "ref": self.ref, "name": self.name, "kind": self.kind, "version": self.version,
            "digest": self.digest, "created": self.created, "aliases": list(self.aliases), "size": self.size,
        }

    def to_json(self) -> dict[str, Any]:
        """The JSON that ``s2s registry show --json`` prints."""
        return {
            **self.summary(), "parents": list(self.parents), "config": self.config, "metrics": self.metrics,
            "metadata": self.metadata, "code": self.code, "files": [f.to_dict() for f in self.files],
            "root": str(self.root),
        }


def check_record(record: Any, source: str) -> dict[str, Any]:
    """Refuse a record (a manifest file, an index row) that is malformed or does not hash to its digest."""
    try:
        check_structure(record)
        canonical_json(record)  # strict JSON throughout: NaN or Infinity anywhere is malformed
        if digest_of(record["manifest"]) != record["digest"]:
            raise IntegrityError(f"manifest {source}: content does not match its digest {record['digest'][:12]}")
    except (KeyError, TypeError, ValueError, AttributeError, RecursionError) as err:
        raise IntegrityError(f"manifest {source}: malformed ({type(err).__name__}: {err})") from None
    return record


def check_structure(record: Any) -> None:
    """Raise ValueError unless ``record`` has the shape of a version record and names nothing a reader could
    follow out of the registry: a valid name and kind, digests of 64 hex digits, file paths relative, with
    no ``..``, each once. A registry copied from someone else is untrusted input; these are its paths."""
    if not isinstance(record, dict) or not isinstance(record.get("manifest"), dict):
        raise ValueError("not a version record")
    m = record["manifest"]
    _require(m.get("schema") == SCHEMA, f"schema {m.get('schema')!r} is not {SCHEMA}")
    _require(_is(str, record.get("digest")) and SHA256_RE.fullmatch(record["digest"]),
             f"digest {record.get('digest')!r} is not 64 hex digits")
    _require(_is(int, record.get("version")) and 1 <= record["version"] <= INT64_MAX,
             f"version {record.get('version')!r} is not a positive integer")
    _require(_is(str, record.get("created")), f"created {record.get('created')!r} is not a timestamp")
    _require(_is(str, m.get("name")) and NAME_RE.fullmatch(m["name"]), f"name {m.get('name')!r} is invalid")
    _require(_is(str, m.get("kind")) and KIND_RE.fullmatch(m["kind"]), f"kind {m.get('kind')!r} is invalid")
    _require(isinstance(m.get("config"), dict), "config is not an object")
    for key in ("metrics", "metadata", "code"):
        _require(isinstance(record.get(key, {}), dict), f"{key} is not an object")
    _require(isinstance(m.get("parents"), list) and all(_is(str, p) and PARENT_RE.fullmatch(p)
                                                        for p in m["parents"]),
             "parents are not name@sha256:<64 hex digits> refs")
    files = m.get("files")
    _require(isinstance(files, list), "files is not a list")
    for entry in files:
        _require(isinstance(entry, dict) and set(entry) == {"path", "size", "sha256"},
                 f"file entry {entry!r} is not {{path, size, sha256}}")
        _require(_is(int, entry["size"]) and 0 <= entry["size"] <= INT64_MAX, f"file size {entry['size']!r} is invalid")
        _require(_is(str, entry["sha256"]) and SHA256_RE.fullmatch(entry["sha256"]),
                 f"file sha256 {entry['sha256']!r} is not 64 hex digits")
        _require(is_safe_relpath(entry["path"]), f"file path {entry['path']!r} is not a plain relative path")
    paths = [entry["path"] for entry in files]
    _require(len(set(paths)) == len(paths), "a file path is listed twice")
    folders = {"/".join(path.split("/")[:k]) for path in paths for k in range(1, path.count("/") + 1)}
    _require(not folders & set(paths), "a file path is also the folder of another")


def is_safe_relpath(path: Any) -> bool:
    """Whether ``path`` is a relative POSIX path that stays below the folder it is joined to: no leading
    ``/``, no ``.``, ``..`` or empty parts, no backslash or control characters, at most 1024 characters and
    255 bytes a part."""
    if not isinstance(path, str) or not path or len(path) > MAX_PATH_CHARS:
        return False
    if "\\" in path or any(ord(ch) < 32 or 127 <= ord(ch) < 160 for ch in path):  # C0, DEL and C1 controls
        return False
    parts = path.split("/")
    return all(part not in ("", ".", "..") and len(part.encode("utf-8")) <= MAX_NAME_BYTES for part in parts) \
        and PurePosixPath(path).as_posix() == path


def _is(kind: type, value: Any) -> bool:
    return isinstance(value, kind) and not isinstance(value, bool)


def _require(ok: Any, why: str) -> None:
    if not ok:
        raise ValueError(why)
