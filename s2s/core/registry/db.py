"""The SQLite index: schema, connections and short write transactions.

WAL mode lets readers run beside one writer; every write is a ``BEGIN IMMEDIATE`` transaction (the write
lock is taken up front, so two writers never deadlock on a lock upgrade) and waits up to ``BUSY_TIMEOUT_S``
for its turn. The schema is created once, under an exclusive file lock, so processes opening a new
registry at the same moment do not race each other.
"""

from __future__ import annotations

import contextlib
import random
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import quote

from s2s.core.errors import RegistryError
from s2s.core.registry.files import file_lock

SCHEMA_VERSION = 1
BUSY_TIMEOUT_S = 60.0

_DDL = """
CREATE TABLE IF NOT EXISTS artifact (
    id         INTEGER PRIMARY KEY,
    name       TEXT NOT NULL UNIQUE,
    kind       TEXT NOT NULL,            -- kept after its versions are removed: a name keeps its kind
    next_vnum  INTEGER NOT NULL DEFAULT 1  -- version numbers are never handed out twice
);
CREATE TABLE IF NOT EXISTS version (
    id          INTEGER PRIMARY KEY,
    artifact_id INTEGER NOT NULL REFERENCES artifact(id),
    vnum        INTEGER NOT NULL,
    digest      TEXT NOT NULL UNIQUE,
    created     TEXT NOT NULL,
    record      TEXT NOT NULL,           -- the JSON of manifests/<digest>.json
    UNIQUE (artifact_id, vnum)
);
CREATE TABLE IF NOT EXISTS file (
    version_id  INTEGER NOT NULL REFERENCES version(id) ON DELETE CASCADE,
    path        TEXT NOT NULL,
    sha256      TEXT NOT NULL,
    size        INTEGER NOT NULL,
    PRIMARY KEY (version_id, path)
);
CREATE INDEX IF NOT EXISTS file_sha256 ON file(sha256);
CREATE TABLE IF NOT EXISTS edge (
    child_id      INTEGER NOT NULL REFERENCES version(id) ON DELETE CASCADE,
    parent_digest TEXT NOT NULL,         -- a parent may be removed later (rm --force): kept by digest
    PRIMARY KEY (child_id, parent_digest)
);
CREATE INDEX IF NOT EXISTS edge_parent ON edge(parent_digest);
CREATE TABLE IF NOT EXISTS alias (
    artifact_id INTEGER NOT NULL REFERENCES artifact(id),
    alias       TEXT NOT NULL,
    version_id  INTEGER NOT NULL REFERENCES version(id) ON DELETE CASCADE,
    PRIMARY KEY (artifact_id, alias)
);
"""


def connect(db_path: Path, lock_path: Path) -> sqlite3.Connection:
    """Open (creating if needed) the index at ``db_path``; ``lock_path`` serialises schema creation."""
    try:
        conn = sqlite3.connect(db_path, timeout=BUSY_TIMEOUT_S, isolation_level=None)
        conn.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
        conn.execute("PRAGMA foreign_keys = ON")
        conn.execute("PRAGMA synchronous = FULL")
        if conn.execute("PRAGMA user_version").fetchone()[0] != SCHEMA_VERSION:
            _create_schema(conn, lock_path)
    except sqlite3.OperationalError as err:  # permissions, a read-only file, a full disk …
        raise RegistryError(f"registry index {db_path}: cannot be opened ({err})") from None
    except sqlite3.DatabaseError as err:  # not a database any more
        raise RegistryError(f"registry index {db_path}: is damaged ({err}); `s2s registry reindex` rebuilds it "
                            "from the manifest files") from None
    return conn


def connect_read_only(db_path: Path) -> sqlite3.Connection:
    """Open the index of a registry that cannot be written (a read-only mount, an archive): immutable, so
    SQLite neither locks nor writes its WAL files."""
    try:
        conn = sqlite3.connect(f"file:{quote(str(db_path))}?mode=ro&immutable=1", uri=True, isolation_level=None)
        version = conn.execute("PRAGMA user_version").fetchone()[0]
    except sqlite3.DatabaseError as err:
        raise RegistryError(f"registry index {db_path}: cannot be read ({err})") from None
    if version != SCHEMA_VERSION:
        raise RegistryError(f"registry index {db_path}: schema v{version}, this s2s reads v{SCHEMA_VERSION}")
    return conn


def _create_schema(conn: sqlite3.Connection, lock_path: Path) -> None:
    with file_lock(lock_path):
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        if version == SCHEMA_VERSION:
            return  # another process created it while we waited
        if version > SCHEMA_VERSION:
            raise RegistryError(f"registry schema v{version} is newer than this s2s understands (v{SCHEMA_VERSION})")
        mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if mode != "wal":
            raise RegistryError(f"registry index: WAL journaling refused (got {mode!r}); use a local filesystem")
        with transaction(conn):
            for statement in filter(str.strip, _DDL.split(";")):
                conn.execute(statement)
            conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")


@contextlib.contextmanager
def transaction(conn: sqlite3.Connection) -> Iterator[sqlite3.Connection]:
    """One short write transaction; rolled back if the block raises."""
    try:
        _begin_immediate(conn)
    except sqlite3.OperationalError as err:
        raise RegistryError(f"registry index: cannot write ({err})") from None
    try:
        yield conn
    except BaseException:
        if conn.in_transaction:  # SQLite may already have rolled back (e.g. after a full disk)
            conn.execute("ROLLBACK")
        raise
    try:
        conn.execute("COMMIT")
    except sqlite3.OperationalError as err:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise RegistryError(f"registry index: cannot commit ({err})") from None


def _begin_immediate(conn: sqlite3.Connection) -> None:
    # busy_timeout already waits for the lock; this loop only covers the rare SQLITE_BUSY that SQLite returns
    # without calling the busy handler (e.g. while another connection recovers the WAL after a crash).
    deadline = time.monotonic() + BUSY_TIMEOUT_S
    while True:
        try:
            conn.execute("BEGIN IMMEDIATE")
            return
        except sqlite3.OperationalError as err:
            if "locked" not in str(err) and "busy" not in str(err):
                raise
            if time.monotonic() > deadline:
                raise RegistryError(f"registry index busy for over {BUSY_TIMEOUT_S:.0f} s; another s2s process "
                                    "holds it") from None
            time.sleep(random.uniform(0.005, 0.05))
