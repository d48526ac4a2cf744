"""Silence Bullet's C-level prints ("argv[0]=", "pybullet build time"): stdout carries ``--json``."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator

_libc = ctypes.CDLL(None)


@contextlib.contextmanager
def silenced_c_stdout() -> Iterator[None]:
    """Point file descriptor 1 at /dev/null while the block runs (C buffers flushed on both sides)."""
    sys.stdout.flush()
    _libc.fflush(None)
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
        _libc.fflush(None)
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)
