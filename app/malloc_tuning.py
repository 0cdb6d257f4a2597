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


def tune_malloc(threshold_bytes: int = THRESHOLD_BYTES) -> bool:
    """Set glibc's mmap and trim thresholds; whether it took (False off glibc, e.g. musl)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return False
    if not hasattr(libc, "gnu_get_libc_version") or not hasattr(libc, "mallopt"):
        return False  # not glibc: its parameters would mean something else, if anything
    mallopt = libc.mallopt
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(
        mallopt(M_MMAP_THRESHOLD, threshold_bytes) == 1
        and mallopt(M_TRIM_THRESHOLD, threshold_bytes) == 1
    )
