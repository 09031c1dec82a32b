"""Forking a process that has used OpenCV.

OpenCV's pthreads thread pool (``parallel_for_``, behind ``cvtColor``, ``remap``, ``resize``...)
keeps worker threads alive between jobs, spinning and then sleeping on their own locks. A
``fork`` copies the locks but not the threads: a child forked while a worker held one waits for
it forever the first time it calls such a function (OpenCV's issue #5150). This hung vico's
reader process at its first ``cvtColor`` after the parent had measured the depth timing with
OpenCV right before starting it. With one thread OpenCV stops its workers, so
:func:`opencv_idle` holds it at one thread around the fork: no worker exists to hold a lock, and
the child (which inherits the setting) runs OpenCV on its calling thread.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator

__all__ = ["opencv_idle"]


@contextlib.contextmanager
def opencv_idle() -> Iterator[None]:
    """OpenCV held at one thread (its pool's workers stopped) inside the block, then restored;
    nothing happens when OpenCV is not imported."""
    cv2 = sys.modules.get("cv2")
    if cv2 is None:
        yield
        return
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(threads)
