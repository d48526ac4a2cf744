"""Keep Bullet's C-level prints ("argv[0]=", "pybullet build time") off stdout, which carries ``--json``."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator

_libc = ctypes.CDLL(None)


@contextlib.contextmanager
def c_stdout_to_stderr() -> Iterator[None]:
    """Point file descriptor 1 at stderr while the block runs (C buffers flushed on both sides)."""
    sys.stdout.flush()
    _libc.fflush(None)
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
        _libc.fflush(None)
    finally:
        os.dup2(saved, 1)
        os.close(saved)
