"""Forking after OpenCV: its pool's workers are stopped around the fork."""

from __future__ import annotations

import multiprocessing as mp
import os
import sys

import cv2
import numpy as np
import pytest

from vico.datasets.forking import opencv_idle


def threads() -> int:
    return len(os.listdir("/proc/self/task"))


def _report(send: object) -> None:
    img = np.zeros((480, 640, 3), np.uint8)
    cv2.cvtColor(img, cv2.COLOR_BGR2RGB)  # hung here when a worker's lock came along
    send.send((cv2.getNumThreads(), threads()))  # type: ignore[attr-defined]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="counts threads in /proc")
def test_opencv_idle_stops_the_pools_workers_for_the_fork_and_restores_them() -> None:
    if cv2.getNumThreads() < 2:
        pytest.skip("OpenCV runs one thread here: it has no pool workers to stop")
    img = np.zeros((480, 640, 3), np.uint8)
    maps = np.zeros((480, 640), np.float32)
    n = cv2.getNumThreads()
    cv2.remap(img, maps, maps, cv2.INTER_LINEAR)  # the pool's workers start
    busy = threads()
    ctx = mp.get_context("fork")
    with opencv_idle():
        assert cv2.getNumThreads() == 1
        assert threads() < busy  # the workers are gone
        receive, send = ctx.Pipe(duplex=False)
        child = ctx.Process(target=_report, args=(send,))
        child.start()
    assert cv2.getNumThreads() == n
    before = threads()
    cv2.remap(img, maps, maps, cv2.INTER_LINEAR)
    assert threads() == before + n - 1  # the parent's pool is back, its workers started again
    assert receive.poll(30), "the forked child did not finish its cvtColor"
    child_threads, child_tasks = receive.recv()
    child.join(10)
    assert child.exitcode == 0
    assert child_threads == 1  # the child runs OpenCV on its own thread
    assert child_tasks == 1
