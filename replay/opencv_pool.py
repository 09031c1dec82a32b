"""OpenCV's thread pool in a replay: its workers sleep when idle instead of spinning.

OpenCV's own pthreads pool (``parallel_for_``) keeps its workers and its calling thread busy-waiting
for the next job, ``OPENCV_THREAD_POOL_ACTIVE_WAIT_WORKER`` (2000) and
``OPENCV_THREAD_POOL_ACTIVE_WAIT_MAIN`` (10000) pause iterations by default, which makes the many
short parallel loops of ArUco detection start fast when nothing else runs. A replay does run
something beside them: the MCAP reader's idle-priority worker decompressing the next chunk
(``vico.datasets.reader_mcap``), which gets no core while the pool spins on both, so the
localizer's thread ends up decompressing in its own time. With the waits at zero the pool sleeps
between jobs and the reader gets the gaps. Measured on the 20 s 640x480 handheld log
(``benchmarks/replay_overhead.py``, best of 4 repeats, against the same command with OpenCV's
defaults): ``vico replay`` per frame 5.84 -> 5.40 ms for marker-ekf-imu and 5.98 -> 5.80 ms for
marker-ekf, CPU per frame 10.2 -> 8.6 and 11.2 -> 9.8 ms. The localizer alone, in a user's own
loop, keeps OpenCV's defaults: it spins to the benefit of its own next job.

OpenCV reads both once, when ``cv2`` is first imported; a value the user set is kept.
"""

from __future__ import annotations

import os
import sys

__all__ = ["SPIN_SETTINGS", "sleep_when_idle"]

#: OpenCV's configuration parameters for the pool's busy waits [pause iterations].
SPIN_SETTINGS = ("OPENCV_THREAD_POOL_ACTIVE_WAIT_WORKER", "OPENCV_THREAD_POOL_ACTIVE_WAIT_MAIN")


def sleep_when_idle() -> bool:
    """Set OpenCV's pool waits to zero for this process and its children, where the user has
    not set them; whether it takes effect here (``False`` once ``cv2`` is already imported)."""
    for name in SPIN_SETTINGS:
        os.environ.setdefault(name, "0")
    return "cv2" not in sys.modules
