"""Keeping freed heap memory mapped while frames stream (glibc), so per-frame arrays cost no page faults.

Every frame allocates arrays of hundreds of kB to tens of MB (decoded images, depth in metres,
rendered buffers). glibc serves those with fresh ``mmap`` pages and returns them on free, so
each frame pays the page faults again: a third of the frame time at 640x480. Inside
:func:`retained_heap` such blocks come from the heap and stay mapped for reuse. Nested and
concurrent uses share one setting. When the last one ends the heap is trimmed and the
thresholds go to where glibc's own dynamic adjustment takes a process that has freed large
blocks (mmap threshold 32 MiB, trim threshold twice that): setting a threshold switches that
adjustment off for good, and its 128 kB starting values would make later code slower.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import threading
from collections.abc import Iterator
from typing import Any

__all__ = ["retained_heap"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_AFTER_MMAP_THRESHOLD = 32 * 1024 * 1024  # glibc's DEFAULT_MMAP_THRESHOLD_MAX on 64-bit
_AFTER_TRIM_THRESHOLD = 2 * _AFTER_MMAP_THRESHOLD
_lock = threading.Lock()
_users = 0


def _libc() -> Any:
    path = ctypes.util.find_library("c")
    if not path:
        return None
    try:
        libc = ctypes.CDLL(path)
    except OSError:
        return None
    return libc if hasattr(libc, "mallopt") else None


_LIBC = _libc()


@contextlib.contextmanager
def retained_heap() -> Iterator[None]:
    """Within the block, large allocations reuse heap memory instead of fresh pages (glibc only)."""
    global _users
    if _LIBC is None:
        yield
        return
    with _lock:
        _users += 1
        if _users == 1:
            _LIBC.mallopt(_M_TRIM_THRESHOLD, 1 << 30)
            _LIBC.mallopt(_M_MMAP_THRESHOLD, 1 << 26)
    try:
        yield
    finally:
        with _lock:
            _users -= 1
            if _users == 0:
                _LIBC.mallopt(_M_TRIM_THRESHOLD, _AFTER_TRIM_THRESHOLD)
                _LIBC.mallopt(_M_MMAP_THRESHOLD, _AFTER_MMAP_THRESHOLD)
                with contextlib.suppress(AttributeError):
                    _LIBC.malloc_trim(0)
