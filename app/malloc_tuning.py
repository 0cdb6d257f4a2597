"""glibc's allocator set for the service's numpy work: freed arrays reused, not unmapped.

By default glibc serves an allocation over 128 KiB with a fresh ``mmap`` and gives it back
on ``free`` (the threshold adapts, but the heap is trimmed again soon after). A plan of Table 1
at 500 Hz allocates and frees hundreds of arrays of 15,001 rows, so every plan took ~1,500 page
faults, 1.3-2.4 ms of kernel time on top of ~12 ms of its own
(``tests/app/test_malloc_tuning.py`` counts them). Fixing the mmap threshold and the trim
threshold at 32 MiB keeps those arrays in the heap between requests: no faults, and the peak
resident size of a plan run did not change (66 MB either way).

Only the service process calls it (``polishcell serve``): it is a process-wide setting, and a
CLI run is too short to care.

The same thresholds keep what a large request freed: the heap is trimmed only from its top,
so one live allocation above a freed region pins it, and every threadpool thread allocates in
an arena of its own. A 38 MB mesh upload through trimesh left ~1 GB resident that way.
:func:`release_after_large_upload` calls ``malloc_trim(0)``, which returns the free pages of
every arena (not only the top), after an upload of 8 MiB or more: uploads are rare, a trim
costs a few milliseconds, and the plans' arrays are back in the heap after one plan. The
thresholds stay, for the plans' latency; measured in ``benchmarks/bench_memory.py``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

#: mallopt parameters (glibc's malloc.h).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
#: The largest mmap threshold glibc accepts on 64-bit (DEFAULT_MMAP_THRESHOLD_MAX).
THRESHOLD_BYTES = 32 * 1024 * 1024


#: An upload at least this large is followed by a trim (:func:`release_after_large_upload`).
RELEASE_AFTER_BYTES = 8 * 1024 * 1024


def _glibc() -> ctypes.CDLL | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    if not hasattr(libc, "gnu_get_libc_version") or not hasattr(libc, "mallopt"):
        return None  # not glibc: its parameters would mean something else, if anything
    return libc


def release_free_memory() -> bool:
    """Give the allocator's free pages back to the system (glibc ``malloc_trim(0)``);
    whether any were (False off glibc)."""
    libc = _glibc()
    if libc is None or not hasattr(libc, "malloc_trim"):
        return False
    trim = libc.malloc_trim
    trim.argtypes = [ctypes.c_size_t]
    trim.restype = ctypes.c_int
    return bool(trim(0) == 1)


def release_after_large_upload(size_bytes: int) -> bool:
    """:func:`release_free_memory` after an upload of :data:`RELEASE_AFTER_BYTES` or more."""
    return size_bytes >= RELEASE_AFTER_BYTES and release_free_memory()


def tune_malloc(threshold_bytes: int = THRESHOLD_BYTES) -> bool:
    """Set glibc's mmap and trim thresholds; whether it took (False off glibc, e.g. musl)."""
    libc = _glibc()
    if libc is None:
        return False
    mallopt = libc.mallopt
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(
        mallopt(M_MMAP_THRESHOLD, threshold_bytes) == 1
        and mallopt(M_TRIM_THRESHOLD, threshold_bytes) == 1
    )
