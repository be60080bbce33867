"""Process settings that decide how fast the CPU pipeline runs: the C allocator's policy for large blocks.

The pipeline allocates and frees arrays of tens to hundreds of MiB for every chunk of frames (FFT spectra, cost
maps of one orientation, colour features). glibc's ``malloc`` serves every block above its mmap threshold
(32 MiB at most) with a fresh ``mmap`` and returns it to the kernel on ``free``, so each new array of the next
chunk is zero-filled by the kernel again, one page fault per 4 KiB page: millions of faults and a large share of
system time in a long track (docs/benchmark.md).

:func:`retain_freed_memory` asks glibc (``mallopt``) to serve large blocks from its heap and to keep what is
freed there (``M_MMAP_MAX = 0``, ``M_TRIM_THRESHOLD`` = 2 GiB), so the next chunk's arrays reuse the same pages:
faults almost vanish (tests/test_runtime.py counts them). The cost is memory the process keeps after a peak
instead of handing it back (a higher peak RSS); it does not grow with the video's length, since every chunk
needs the same blocks.

It is process-wide, so it is a config switch (``retain_freed_memory``, default true) applied by the CLI
commands and by :class:`torchpose.tracker.Tracker`, and a function for code that uses the other modules alone.
Only glibc (Linux) has these options; elsewhere it does nothing and returns False. The same effect is had from
the environment at start-up (``MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=2147483647``) or from another
allocator (jemalloc, tcmalloc) preloaded.

References:
    glibc manual, "Malloc Tunable Parameters" (``mallopt``, ``M_MMAP_MAX``, ``M_TRIM_THRESHOLD``);
    PyTorch performance tuning guide, CPU: "Switch Memory allocator".
"""

from __future__ import annotations

import ctypes
import logging

__all__ = ["retain_freed_memory"]

log = logging.getLogger(__name__)

_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_TRIM = 2**31 - 1  # mallopt takes a C int: the largest, 2 GiB of free heap top before it is trimmed
_applied = False


def _glibc():
    try:
        lib = ctypes.CDLL(None)
    except OSError:
        return None
    if not hasattr(lib, "gnu_get_libc_version") or not hasattr(lib, "mallopt"):
        return None  # not glibc (macOS, Windows, musl): no such tunables
    lib.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    lib.mallopt.restype = ctypes.c_int
    return lib


def retain_freed_memory() -> bool:
    """Let glibc keep freed large blocks for reuse instead of unmapping them (see the module docstring).

    Idempotent and process-wide; it cannot be undone from here (glibc's dynamic threshold is off once set).

    Returns:
        True when glibc accepted both settings (now or in an earlier call), False where there is no glibc.
    """
    global _applied
    if _applied:
        return True
    lib = _glibc()
    if lib is None:
        return False
    ok = bool(lib.mallopt(_M_MMAP_MAX, 0)) and bool(lib.mallopt(_M_TRIM_THRESHOLD, _TRIM))
    if ok:
        _applied = True
        log.debug(
            "glibc malloc: large blocks from the heap, freed memory kept (M_MMAP_MAX=0, M_TRIM_THRESHOLD=%d)", _TRIM
        )
    return ok
