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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from s2s.core.errors import IntegrityError

SCHEMA = 1


def canonical_json(obj: Any) -> bytes:
    """Deterministic JSON: sorted keys, no whitespace, UTF-8."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode("utf-8")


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
    return (json.dumps(record, indent=1, sort_keys=True, ensure_ascii=False) + "\n").encode("utf-8")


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
    def from_record(cls, record: dict[str, Any], aliases: tuple[str, ...] = (), root: Path = Path()) -> Version:
        m = record["manifest"]
        return cls(
            name=m["name"], kind=m["kind"], version=int(record["version"]), digest=record["digest"],
            created=record["created"], files=tuple(FileEntry(**f) for f in m["files"]),
            config=m["config"], parents=tuple(m["parents"]), metrics=record.get("metrics", {}),
            metadata=record.get("metadata", {}), code=record.get("code", {}), aliases=aliases, root=root,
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
    """Refuse a manifest file whose content does not hash to its recorded digest."""
    try:
        digest = record["digest"]
        if digest_of(record["manifest"]) != digest:
            raise IntegrityError(f"manifest {source}: content does not match its digest {digest[:12]}")
        if not isinstance(record["version"], int) or isinstance(record["version"], bool) or record["version"] < 1:
            raise ValueError(f"version {record['version']!r} is not a positive integer")
        if not isinstance(record["created"], str):
            raise ValueError(f"created {record['created']!r} is not a timestamp")
        Version.from_record(record)
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise IntegrityError(f"manifest {source}: malformed ({type(err).__name__}: {err})") from None
    return record
