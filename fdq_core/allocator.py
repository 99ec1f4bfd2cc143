"""Keep freed memory in the process instead of handing it back to the kernel (glibc malloc).

Why: glibc serves large blocks (above a threshold that only grows up to the largest block freed so
far) with a fresh mmap() and unmaps them on free, and trims the heap top back to the kernel. A CQL
update allocates activations of ~16 MB (3 x 10 sampled actions x 256 states x 256 units x 2 critics)
many times over, so each update first-touched ~100 MB of new pages: page faults and kernel zeroing
instead of arithmetic. Serving such blocks from the heap and never trimming it made CQL updates
1.3x faster on the reference machine (TD3+BC's blocks are small: unchanged). The cost: a training
process keeps its peak heap until it exits, which is what a trainer wants anyway.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_applied: bool | None = None


def keep_freed_memory(mmap_threshold: int = 1 << 30) -> bool:
    """Blocks below `mmap_threshold` come from the heap, and the heap is never trimmed.

    Process-wide and idempotent; a no-op (False) where the C library is not glibc. glibc caps the
    threshold (32 MiB on older releases): the largest value it accepts is used.
    """
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    value = int(mmap_threshold)
    while value >= (1 << 20) and not mallopt(_M_MMAP_THRESHOLD, value):
        value //= 2
    _applied = bool(value >= (1 << 20)) and bool(mallopt(_M_TRIM_THRESHOLD, 2 * value))
    return _applied
