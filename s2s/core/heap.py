"""How the process's heap treats large freed blocks: keep them for reuse, or hand them back to the kernel.

glibc serves every allocation above its mmap threshold (128 kB, raised on the fly up to 32 MB) with a fresh
``mmap`` and returns it to the kernel on free, and trims the heap's free top beyond its trim threshold. A
batched env step at N = 4096 allocates tensors of 1–50 MB dozens of times a step, so every one of them is
new pages the kernel must zero-fill and fault in — time spent in the kernel, not in arithmetic. ``retain``
raises both thresholds to :data:`RETAINED_BYTES`: blocks come from the heap and freed ones stay there for
the next step (docs/train.md, "Throughput"). The price is that the process keeps its high-water mark
resident until it exits, instead of shrinking between stages. ``system`` leaves glibc's defaults alone.

Only glibc has these knobs; elsewhere (macOS, musl) :func:`configure` changes nothing and says so.
"""

from __future__ import annotations

import ctypes

from s2s.core.errors import ConfigError

RETAIN, SYSTEM = "retain", "system"
MODES = (RETAIN, SYSTEM)
DEFAULT = RETAIN
ENV_VAR = "S2S_HEAP"
RETAINED_BYTES = 1 << 30  # blocks up to 1 GiB come from (and go back to) the heap
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt parameter numbers, glibc's malloc.h


def configure(mode: str) -> bool:
    """Apply ``mode`` (one of :data:`MODES`) to this process's allocator from now on; True when it changed
    glibc's settings. ``system`` changes nothing (a process already set to ``retain`` stays so)."""
    if mode not in MODES:
        raise ConfigError(f"heap mode {mode!r} (--heap, env {ENV_VAR}): expected {' or '.join(MODES)}")
    if mode == SYSTEM:
        return False
    libc = _glibc()
    if libc is None:
        return False
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, RETAINED_BYTES) and libc.mallopt(_M_TRIM_THRESHOLD, RETAINED_BYTES))


def _glibc() -> ctypes.CDLL | None:
    """The C library this process runs on, when it is glibc (the one with ``gnu_get_libc_version``)."""
    try:
        libc = ctypes.CDLL(None)
    except OSError:
        return None
    if not hasattr(libc, "gnu_get_libc_version") or not hasattr(libc, "mallopt"):
        return None
    libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    libc.mallopt.restype = ctypes.c_int
    return libc
