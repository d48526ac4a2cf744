"""How the process's heap treats large freed blocks: keep them for reuse, or hand them back to the kernel.

glibc serves every allocation above its mmap threshold (128 kB, raised on the fly up to 32 MB) with a fresh
``mmap`` and returns it to the kernel on free, and trims the heap's free top beyond its trim threshold. A
batched env step at N = 4096 allocates tensors of 1–50 MB dozens of times a step, so every one of them is
new pages the kernel must zero-fill and fault in — time spent in the kernel, not in arithmetic. ``retain``
raises both thresholds (to :data:`RETAINED_BYTES`; glibc before 2.35 refuses more than 32 MiB for the mmap
threshold, which is then used): blocks come from the heap and freed ones stay there for the next step
(docs/train.md, "Throughput"). The price: the process keeps its high-water mark resident instead of
shrinking between stages; :func:`release` hands free heap pages back where a long process changes phase
(``s2s reproduce`` calls it between steps). ``system`` leaves glibc's defaults alone.

What it does not reach: threads other than the main one allocate from arenas of at most 64 MiB (larger
blocks there are still mapped), processes started with ``spawn`` (collection workers) start with glibc's
defaults, and a ``GLIBC_TUNABLES`` malloc setting of the user's is overridden by ``retain``. Only glibc has
these knobs; elsewhere (macOS, musl, Windows) :func:`configure` changes nothing and returns False.
"""

from __future__ import annotations

import ctypes

from s2s.core.errors import ConfigError

RETAIN, SYSTEM = "retain", "system"
MODES = (RETAIN, SYSTEM)
DEFAULT = RETAIN
ENV_VAR = "S2S_HEAP"
RETAINED_BYTES = 1 << 30  # blocks up to 1 GiB come from (and go back to) the heap
OLD_GLIBC_MMAP_MAX = 32 << 20  # the largest mmap threshold glibc < 2.35 accepts on 64-bit systems
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt parameter numbers, glibc's malloc.h
_mode = SYSTEM  # what configure() last applied (a process nobody configured has glibc's defaults)


def mode() -> str:
    """The mode this process was configured with (:func:`configure`), for processes it starts."""
    return _mode


def configure(mode: str) -> bool:
    """Apply ``mode`` (one of :data:`MODES`) to this process's allocator from now on; True when glibc took
    both settings. ``system`` changes nothing (a process already set to ``retain`` stays so)."""
    global _mode
    if mode not in MODES:
        raise ConfigError(f"heap mode {mode!r} (--heap, env {ENV_VAR}): expected {' or '.join(MODES)}")
    _mode = mode
    libc = _glibc()
    if mode == SYSTEM or libc is None:
        return False
    mapped = libc.mallopt(_M_MMAP_THRESHOLD, RETAINED_BYTES) or libc.mallopt(_M_MMAP_THRESHOLD, OLD_GLIBC_MMAP_MAX)
    trimmed = libc.mallopt(_M_TRIM_THRESHOLD, RETAINED_BYTES)
    return bool(mapped and trimmed)


def release() -> None:
    """Hand the heap's free pages back to the kernel now (glibc's ``malloc_trim``; elsewhere nothing)."""
    libc = _glibc()
    if libc is not None:
        libc.malloc_trim(0)


def _glibc() -> ctypes.CDLL | None:
    """The C library this process runs on, when it is glibc (the one with ``gnu_get_libc_version``)."""
    try:
        libc = ctypes.CDLL(None)
    except (OSError, TypeError):  # Windows: no handle for the process itself
        return None
    if not all(hasattr(libc, name) for name in ("gnu_get_libc_version", "mallopt", "malloc_trim")):
        return None
    libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    libc.mallopt.restype = ctypes.c_int
    libc.malloc_trim.argtypes = [ctypes.c_size_t]
    return libc
