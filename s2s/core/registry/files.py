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

A registry folder may come from someone else, so nothing in it is followed out of it: every path the
registry writes, reads or deletes is checked to be reached from the root without a symlink
(:meth:`RegistryTree.inside`), stored files are opened with ``O_NOFOLLOW`` and must be regular files, and folders
are listed without following links.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import shutil
import stat
import uuid
from collections.abc import Iterator
from pathlib import Path

from s2s.core.errors import IntegrityError, RegistryError
from s2s.core.registry.manifest import is_safe_relpath
from s2s.core.registry.refs import check_alias, check_name

CHUNK = 1 << 20
MARKER = "s2s-registry.json"  # written when a registry is created; its format line says which layout it has
FORMAT = "s2s.registry/1"
MARKER_PART = f".{MARKER}.part-"  # the marker being written by a process creating the registry right now
_HEX64 = frozenset("0123456789abcdef")


class RegistryTree:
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
        self.marker = root / MARKER

    def create(self) -> None:
        """The registry's folders and its marker; the root's parent must exist (a mistyped path is an error,
        not a new tree of folders)."""
        if not self.root.exists() and not self.root.parent.is_dir():
            raise RegistryError(f"registry {self.root}: its parent folder {self.root.parent} does not exist")
        try:
            self.root.mkdir(exist_ok=True)
            if not self.marker.exists():  # first, so a folder s2s began to fill is always recognisable
                part = self.root / f"{MARKER_PART}{uuid.uuid4().hex}"
                part.write_bytes((json.dumps({"format": FORMAT}) + "\n").encode())
                os.replace(part, self.marker)
            for d in (self.objects, self.manifests, self.refs, self.views, self.tmp):
                d.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise RegistryError(f"registry {self.root}: cannot create its folders ({err.strerror})") from None

    def check_folders(self) -> None:
        """Refuse a registry whose own folders or files are symlinks (or of the wrong type): acting on them
        would act on whatever they point to."""
        folders = (self.objects.parent, self.objects, self.manifests, self.refs, self.views, self.tmp, self.runs)
        files = (self.db, self.db.with_name(self.db.name + "-wal"), self.db.with_name(self.db.name + "-shm"),
                 self.gc_lock, self.init_lock, self.marker)
        for path, want_dir in [*((f, True) for f in folders), *((f, False) for f in files)]:
            try:
                mode = path.lstat().st_mode
            except FileNotFoundError:
                continue
            if stat.S_ISLNK(mode) or not (stat.S_ISDIR(mode) if want_dir else stat.S_ISREG(mode)):
                what = "a symlink" if stat.S_ISLNK(mode) else ("not a folder" if want_dir else "not a regular file")
                raise RegistryError(f"registry {self.root}: {path.relative_to(self.root)} is {what}; "
                                    "refusing to use a registry whose own entries are not real "
                                    f"{'folders' if want_dir else 'files'}")

    def inside(self, path: Path) -> Path:
        """``path`` if it lies under the root and no folder between them is a symlink (the last part may be
        one: it is then acted on itself, never followed); else RegistryError."""
        try:
            parts = path.relative_to(self.root).parts
        except ValueError:
            raise RegistryError(f"registry {self.root}: {path} is outside it") from None
        folder = self.root
        for part in parts[:-1]:
            folder = folder / part
            if folder.is_symlink():
                raise RegistryError(f"registry {self.root}: {folder.relative_to(self.root)} is a symlink; "
                                    "refusing to follow it out of the registry")
        return path

    def blob(self, sha256: str) -> Path:
        return self.objects / _hex64(sha256)[:2] / sha256[2:]

    def manifest(self, digest: str) -> Path:
        return self.manifests / f"{_hex64(digest)}.json"

    def view(self, digest: str) -> Path:
        return self.views / _hex64(digest)

    def alias_file(self, name: str, alias: str) -> Path:
        return self.refs / check_name(name) / check_alias(alias)

    def remove(self, path: Path) -> None:
        """Delete a file, link or folder of the registry (links themselves, never what they point to)."""
        remove_tree(self.inside(path))

    def write(self, path: Path, data: bytes) -> None:
        """:func:`write_atomic` into the registry, refusing a path that leads out of it."""
        write_atomic(self.inside(path), data, self.tmp)

    def read(self, path: Path) -> bytes:
        """The bytes of one of the registry's own files, which must be a regular file reached without links."""
        with open_regular(self.inside(path)) as fh:
            return fh.read()


def _hex64(digest: str) -> str:
    """A sha256 as the store names it; anything else (``../x``, a short string) is an integrity error, never a
    path."""
    if not isinstance(digest, str) or len(digest) != 64 or not _HEX64.issuperset(digest):
        raise IntegrityError(f"digest {digest!r} is not 64 lower-case hex digits")
    return digest


def open_regular(path: Path):  # noqa: ANN201 (a binary file object)
    """Open ``path`` for reading without following a final symlink and without blocking on a FIFO; refuse
    anything but a regular file (OSError)."""
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(errno.EINVAL, "not a regular file", str(path))
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def list_entries(folder: Path) -> list[tuple[Path, bool]]:
    """``(path, is a real folder)`` of each entry of ``folder``, sorted; links are entries, never followed."""
    try:
        with os.scandir(folder) as it:
            return sorted((Path(e.path), e.is_dir(follow_symlinks=False)) for e in it)
    except FileNotFoundError:
        return []


def hash_file(path: Path) -> tuple[str, int]:
    """sha256 hex digest and size of a regular file (never through a final symlink), read in 1 MiB chunks."""
    h = hashlib.sha256()
    size = 0
    with open_regular(path) as fh:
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


def place_blob(staged: Path, layout: RegistryTree) -> tuple[str, int]:
    """Move a staged file into the object store under its sha256; an identical blob is reused."""
    sha, size = hash_file(staged)
    target = layout.inside(layout.blob(sha))
    if target.is_file() and not target.is_symlink():
        staged.unlink()
        return sha, size
    if target.is_dir() and not target.is_symlink():
        raise IntegrityError(f"registry {layout.root}: blob {sha[:12]} is a folder; run `s2s registry verify`")
    fsync_file(staged)
    os.chmod(staged, stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH)
    ensure_dir(target.parent)
    os.replace(staged, target)  # over a planted link too: the link is replaced, its target untouched
    fsync_dir(target.parent)
    return sha, size


def build_view(layout: RegistryTree, digest: str, files: list[tuple[str, str]]) -> Path:
    """Materialise ``views/<digest>/`` from ``(relative path, sha256)`` pairs; idempotent and atomic. A view
    already there is kept only if every file in it is its blob (a planted or damaged view is rebuilt), and
    every blob must be a regular file of the store (IntegrityError otherwise: run ``registry verify``)."""
    view = layout.inside(layout.view(digest))
    if view_is_whole(layout, view, files):
        return view
    blobs = [(relpath, regular_blob(layout, sha)) for relpath, sha in files]
    remove_tree(view)
    scratch = layout.tmp / f"view-{uuid.uuid4().hex}"
    try:
        for relpath, blob in blobs:
            dest = scratch / relpath  # relpath is checked by the manifest (no "..", not absolute)
            dest.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(blob, dest, follow_symlinks=False)
            except OSError:  # a filesystem without hard links: copy (blobs stay the source of truth)
                with open_regular(blob) as source, open(dest, "xb") as out:
                    shutil.copyfileobj(source, out, CHUNK)
        scratch.mkdir(parents=True, exist_ok=True)  # a version with no files still gets its folder
        try:
            os.replace(scratch, view)
        except OSError:
            if not view.is_dir():  # lost a race with another process building the same view: fine
                raise
    except OSError as err:
        raise IntegrityError(f"registry {layout.root}: the view of {digest[:12]} cannot be built "
                             f"({err.strerror or err}); run `s2s registry verify`") from None
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return view


def regular_blob(layout: RegistryTree, sha256: str) -> Path:
    """The blob's path, if it is a regular file reached without links; IntegrityError otherwise."""
    blob = layout.inside(layout.blob(sha256))
    try:
        mode = blob.lstat().st_mode
    except FileNotFoundError:
        raise IntegrityError(f"registry {layout.root}: blob {sha256[:12]} is missing; "
                             "run `s2s registry verify`") from None
    if not stat.S_ISREG(mode):
        raise IntegrityError(f"registry {layout.root}: blob {sha256[:12]} is not a regular file; run "
                             "`s2s registry verify`")
    return blob


def view_is_whole(layout: RegistryTree, view: Path, files: list[tuple[str, str]]) -> bool:
    """Whether ``view`` is a real folder whose every file is (a hard link to, or a copy of) its blob, reached
    without links."""
    try:
        if not stat.S_ISDIR(view.lstat().st_mode):
            return False
        for relpath, sha in files:
            path = layout.inside(view / relpath)
            here, there = path.lstat(), regular_blob(layout, sha).lstat()
            if not stat.S_ISREG(here.st_mode):
                return False
            if (here.st_dev, here.st_ino) != (there.st_dev, there.st_ino) and hash_file(path)[0] != sha:
                return False
    except (OSError, RegistryError, IntegrityError):
        return False
    return True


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
        if not is_safe_relpath(rel):
            raise RegistryError(f"staged file {rel!r}: its name has control characters or a part over 255 bytes")
        if path.is_symlink():
            raise RegistryError(f"staged file {rel}: is a symlink; publish real files")
        if path.is_file():
            out.append((rel, path))
        elif not path.is_dir():
            raise RegistryError(f"staged file {rel}: is not a regular file")
    return out


def copy_into(src: Path, dest: Path) -> None:
    """Copy a file, or the regular files of a folder, into ``dest`` (contents only: permissions are not
    copied). The path given is followed if it is a link; inside a folder nothing is: a symlink, a FIFO or a
    device there is refused, so publishing a folder never stores what lies outside it."""
    if src.is_file():
        _copy_regular(src, dest / src.name, src)
        return
    found = 0
    for folder, subfolders, names in os.walk(src, onerror=_raise):
        for name in sorted(subfolders) + sorted(names):
            path = Path(folder) / name
            mode = path.lstat().st_mode
            if stat.S_ISLNK(mode):
                raise RegistryError(f"{path}: is a symlink; only real files are published (copy what it points to)")
            if stat.S_ISREG(mode):
                _copy_regular(path, dest / path.relative_to(src), path)
                found += 1
            elif not stat.S_ISDIR(mode):
                raise RegistryError(f"{path}: is not a regular file (a FIFO, socket or device)")
    if not found:
        raise RegistryError(f"{src}: holds no files to publish")


def _copy_regular(path: Path, target: Path, shown: Path) -> None:
    try:
        source = open_regular(path)
    except OSError as err:
        raise RegistryError(f"{shown}: cannot be published ({err.strerror or err})") from None
    target.parent.mkdir(parents=True, exist_ok=True)
    with source, open(target, "xb") as out:
        shutil.copyfileobj(source, out, CHUNK)


def _raise(err: OSError) -> None:
    raise err


@contextlib.contextmanager
def file_lock(path: Path, *, shared: bool = False, blocking: bool = True) -> Iterator[bool]:
    """An ``flock`` held for the block; yields False if non-blocking and someone else holds it."""
    try:  # flock needs no write access; never through a link, never blocking on a FIFO
        fd = os.open(path, os.O_RDONLY | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
    except OSError as err:
        raise RegistryError(f"registry {path.parent}: cannot open {path.name} ({err.strerror})") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise RegistryError(f"registry {path.parent}: {path.name} is not a regular file")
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
