"""The registry's on-disk layout and the file operations that keep it crash-safe.

    <registry>/
      registry.db                 SQLite index (WAL); rebuildable from manifests/ and refs/
      objects/sha256/ab/cdef…     content-addressed blobs, read-only (0444), never modified
      manifests/<digest>.json     one record per version (manifest + version number, metrics, …)
      refs/<name>/<alias>         the digest an alias points to
      views/<digest>/<path>       a version's files under their own names (hard links to the blobs)
      tmp/                        staging; anything here without a live owner is garbage
      gc.lock                     shared by publishers and alias changes, exclusive for gc / rm / reindex
      init.lock                   held while the first process creates the index schema

Every file reaches its final place by write-to-temp, fsync, ``os.replace``, fsync of the directory, so a
process killed at any moment leaves either the old state or the new one, never a torn file.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import shutil
import stat
import uuid
from collections.abc import Iterator
from pathlib import Path

from s2s.core.errors import RegistryError

CHUNK = 1 << 20


class Layout:
    """Paths inside one registry folder."""

    def __init__(self, root: Path):
        self.root = root
        self.db = root / "registry.db"
        self.objects = root / "objects" / "sha256"
        self.manifests = root / "manifests"
        self.refs = root / "refs"
        self.views = root / "views"
        self.tmp = root / "tmp"
        self.runs = root / "runs"  # resumable state of unfinished stage runs (checkpoints), one folder per run
        self.gc_lock = root / "gc.lock"
        self.init_lock = root / "init.lock"

    def create(self) -> None:
        try:
            for d in (self.objects, self.manifests, self.refs, self.views, self.tmp):
                d.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise RegistryError(f"registry {self.root}: cannot create its folders ({err.strerror})") from None

    def blob(self, sha256: str) -> Path:
        return self.objects / sha256[:2] / sha256[2:]

    def manifest(self, digest: str) -> Path:
        return self.manifests / f"{digest}.json"

    def view(self, digest: str) -> Path:
        return self.views / digest

    def alias_file(self, name: str, alias: str) -> Path:
        return self.refs / name / alias


def hash_file(path: Path) -> tuple[str, int]:
    """sha256 hex digest and size of a file, read in 1 MiB chunks."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(CHUNK):
            h.update(chunk)
            size += len(chunk)
    return h.hexdigest(), size


def fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def ensure_dir(path: Path) -> None:
    """Create a folder (and its parents) durably: a new entry is fsynced into its parent folder."""
    if path.is_dir():
        return
    ensure_dir(path.parent)
    try:
        path.mkdir()
    except FileExistsError:
        return
    fsync_dir(path.parent)


def write_atomic(path: Path, data: bytes, tmp_dir: Path) -> None:
    """Write ``data`` to ``path`` so that readers see the old content or the new, never a part."""
    ensure_dir(path.parent)
    part = tmp_dir / f"{uuid.uuid4().hex}.part"
    with open(part, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(part, path)
    fsync_dir(path.parent)


def place_blob(staged: Path, layout: Layout) -> tuple[str, int]:
    """Move a staged file into the object store under its sha256; an identical blob is reused."""
    sha, size = hash_file(staged)
    target = layout.blob(sha)
    if target.exists():
        staged.unlink()
        return sha, size
    fsync_file(staged)
    os.chmod(staged, stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH)
    ensure_dir(target.parent)
    os.replace(staged, target)
    fsync_dir(target.parent)
    return sha, size


def build_view(layout: Layout, digest: str, files: list[tuple[str, str]]) -> Path:
    """Materialise ``views/<digest>/`` from ``(relative path, sha256)`` pairs; idempotent and atomic."""
    view = layout.view(digest)
    if view.is_dir():
        return view
    scratch = layout.tmp / f"view-{uuid.uuid4().hex}"
    try:
        for relpath, sha in files:
            dest = scratch / relpath
            dest.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(layout.blob(sha), dest)
            except OSError:  # a filesystem without hard links: copy (blobs stay the source of truth)
                shutil.copyfile(layout.blob(sha), dest)
        scratch.mkdir(parents=True, exist_ok=True)  # a version with no files still gets its folder
        try:
            os.replace(scratch, view)
        except OSError:
            if not view.is_dir():  # lost a race with another process building the same view: fine
                raise
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return view


def staged_files(folder: Path) -> list[tuple[str, Path]]:
    """Regular files under a staging folder as ``(posix relative path, absolute path)``, sorted.

    Checked before anything is stored: no symlinks, no special files, names that are valid UTF-8.
    """
    out = []
    for path in sorted(folder.rglob("*")):
        rel = path.relative_to(folder).as_posix()
        try:
            rel.encode("utf-8")
        except UnicodeEncodeError:
            raise RegistryError(f"staged file {rel!r}: its name is not valid UTF-8") from None
        if path.is_symlink():
            raise RegistryError(f"staged file {rel}: is a symlink; publish real files")
        if path.is_file():
            out.append((rel, path))
        elif not path.is_dir():
            raise RegistryError(f"staged file {rel}: is not a regular file")
    return out


def copy_into(src: Path, dest: Path) -> None:
    """Copy a file or the files of a folder into ``dest`` (contents only: permissions are not copied)."""
    files = [src] if src.is_file() else sorted(p for p in src.rglob("*") if p.is_file() or p.is_symlink())
    for path in files:
        target = dest / (src.name if path == src else path.relative_to(src))
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, target)


@contextlib.contextmanager
def file_lock(path: Path, *, shared: bool = False, blocking: bool = True) -> Iterator[bool]:
    """An ``flock`` held for the block; yields False if non-blocking and someone else holds it."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CREAT, 0o644)  # flock needs no write access
    except OSError as err:
        raise RegistryError(f"registry {path.parent}: cannot open {path.name} ({err.strerror})") from None
    try:
        mode = (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | (0 if blocking else fcntl.LOCK_NB)
        try:
            fcntl.flock(fd, mode)
        except BlockingIOError:
            yield False
            return
        yield True
    finally:
        os.close(fd)  # closing releases the lock


def remove_tree(path: Path) -> None:
    """Delete a file or a folder, read-only entries included; a path already gone is fine."""
    def make_writable_and_retry(func, failed, _exc_info):  # noqa: ANN001
        with contextlib.suppress(OSError):
            os.chmod(os.path.dirname(failed), 0o755)
            func(failed)

    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, onerror=make_writable_and_retry)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
