"""A log's events read and decoded in another process, handed over through shared memory.

``ProcessEvents(log, start_ns, end_ns, rgb=..., depth=..., imu=..., ground_truth=...)`` yields
what ``log.events(...)`` yields, in the same order and with the same values, but the reading,
decompression, image conversion, depth scaling and registration, and colour/depth pairing run
in a child process, on another core, while the caller's thread runs the localizer.

How frames travel:

* the parent allocates one ``multiprocessing.shared_memory`` segment holding a ring of
  ``slots`` frame buffers, each large enough for one colour image (``H x W x 3`` bytes) and one
  depth image (``H x W`` float32) at the log's resolution;
* the child takes the next slot of the ring once it is free (a semaphore counts the free ones),
  writes the frame's pixels into it and sends one small message (slot, stamp, which images,
  and the IMU samples since the previous frame, packed as arrays), so the order of events is
  kept and a frame costs the parent one read of the pipe;
* the parent copies the images out of the slot (one ``memcpy`` each: a localizer may keep a
  frame as its keyframe, so the frame must not alias a buffer that is about to be reused),
  frees the slot and yields the frame. No image is pickled; memory stays flat in the log's
  length (``slots`` frames in flight).

With ``truth_every`` (and ``ground_truth``), the child also sends the ground truth it has
gathered so far after every ``truth_every`` frames, less often on long logs
(:meth:`ProcessEvents.ground_truth_so_far`), so that the replay's controller can run on it
during the pass (:mod:`vico.replay.ahead`).

Failures: an error in the child (a corrupt log, a bad message) is sent over and raised in the
parent as the same :class:`~vico.datasets.errors.VicoError` type with the same message; a child
that dies without a word (killed, crashed) is a :class:`~vico.datasets.errors.LogError` naming
the log and the exit code. The segment's name is unlinked before a forked child starts (it
inherits the mapping), or once a spawned one has attached (its first message), so the memory
goes with the last process mapping it, even when every process of the run is killed. The
parent ends the child in every case
(``close()``, also when the caller stops iterating early), so no process or segment outlives a
run.

The child is forked where the platform allows it (it reopens the log by path and options;
nothing of the parent's open log is used), else spawned.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing as mp
import os
import sys
import traceback
from collections.abc import Iterator
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import errors
from .errors import LogError, VicoError
from .forking import opencv_idle
from .types import ImuSample, RGBDFrame

if TYPE_CHECKING:
    from multiprocessing.process import BaseProcess

    from .logs import EventStats, Log, LogOptions
    from .types import CameraIntrinsics, Trajectory

__all__ = ["ENABLED", "ProcessEvents", "available_cores", "process_reader_available"]

#: Whether ``reader="auto"`` may start a reader process; ``vico benchmark``'s workers turn it
#: off when each has one core's share (the reader would only take time from the other worker).
ENABLED = True

_NICE = 10  # the reader's niceness over the caller's (see _child)
#: Reports of the ground truth so far (``truth_every``) come at least ``1 / TRUTH_GROWTH`` of
#: the frames so far apart (``vico.replay.ahead`` hands them over every second, or every 1/20
#: of the log so far; 40 keeps the reports of a log of 600 frames or fewer every
#: ``truth_every = 15`` frames).
TRUTH_GROWTH = 40
_IMU_BATCH = 256  # IMU samples per message at most (flushed before every frame anyway)


def process_reader_available() -> bool:
    """Whether a reader process can run beside the caller on a core of its own: two cores or
    more, :data:`ENABLED`, and a caller that may have children (a daemonic process, such as a
    worker of ``multiprocessing.Pool`` or of a dask cluster, may not)."""
    if not ENABLED or mp.current_process().daemon:
        return False
    return available_cores() >= 2


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS tells it)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _context() -> Any:
    methods = mp.get_all_start_methods()
    return mp.get_context("fork" if "fork" in methods else "spawn")


def _slot_bytes(K: CameraIntrinsics) -> tuple[int, int]:
    """Bytes of the colour and of the depth image of one frame."""
    pixels = K.width * K.height
    return pixels * 3, pixels * 4


def _imu_batch(batch: list[ImuSample]) -> tuple[Any, ...]:
    """IMU samples packed for the pipe: stamps, rates and forces as arrays (cheap to pickle),
    the frame ids as one string when they are all the same (the usual case)."""
    ids = {s.frame_id for s in batch}
    return (
        np.array([s.stamp_ns for s in batch], np.int64),
        np.array([s.gyro_rad_s for s in batch], np.float64).reshape(-1, 3),
        np.array([s.accel_m_s2 for s in batch], np.float64).reshape(-1, 3),
        ids.pop() if len(ids) == 1 else [s.frame_id for s in batch],
    )


def _imu_samples(packed: tuple[Any, ...] | None) -> list[ImuSample]:
    """The samples :func:`_imu_batch` packed; their arrays are rows of copies no one else holds."""
    if packed is None:
        return []
    stamps, gyro, accel, ids = packed
    stamp_list = stamps.tolist()
    frame_ids = [ids] * len(stamp_list) if isinstance(ids, str) else ids
    return [
        ImuSample(s, g, a, f)
        for s, g, a, f in zip(stamp_list, gyro.copy(), accel.copy(), frame_ids, strict=True)
    ]


def _child(
    path: str,
    options: LogOptions,
    window: tuple[int | None, int | None],
    streams: tuple[bool, bool, bool, bool],
    shm_ref: SharedMemory | str,
    slots: int,
    slot_size: int,
    rgb_bytes: int,
    conn: Connection,
    free: Any,
    truth_every: int = 0,
) -> None:
    """The reader process: ``log.events(...)`` into the ring, messages to ``conn``; with
    ``truth_every`` (and ground truth asked for), the ground truth gathered so far after every
    ``truth_every`` frames, or every ``1 / TRUTH_GROWTH`` of the frames so far when that is more.

    Slots are filled in ring order (``k % slots``) and the parent frees them in the order it
    receives them, so ``free`` (a semaphore counting free slots) is all the two share.
    """
    shm: SharedMemory | None = None
    with contextlib.suppress(AttributeError, OSError):
        # Below the localizer's threads: the ring lets the reader work ahead in the time they
        # leave, instead of taking a core from them when they want both. Its threads inherit
        # this. Measured (steady-state time per frame over the localizer alone, 2 cores,
        # medians of 6-12 interleaved runs): marker-ekf-imu +9.1 -> +7.9 %, marker +10.1 ->
        # +5.8 %, orb-vo on TUM fr1_xyz +7.0 -> +3.0 %, p2plane +0.8 -> +1.3 % (noise).
        os.nice(_NICE)
    try:
        from .logs import open_log

        # Attaching (spawned) registers the name with the resource tracker, which this process
        # shares with the parent: the parent's unlink unregisters it once.
        # forked: the parent's mapping, inherited (its name is gone already); spawned: by name
        shm = shm_ref if isinstance(shm_ref, SharedMemory) else SharedMemory(name=shm_ref)
        buf = shm.buf
        assert buf is not None
        rgb, depth, imu, ground_truth = streams
        view = dview = None
        sent = 0
        next_truth = truth_every  # frames sent at the next report of the ground truth so far
        with open_log(Path(path), options) as log:
            batch: list[ImuSample] = []
            for event in log.events(
                window[0], window[1], rgb=rgb, depth=depth, imu=imu, ground_truth=ground_truth
            ):
                if isinstance(event, ImuSample):
                    batch.append(event)
                    if len(batch) >= _IMU_BATCH:
                        conn.send(("imu", _imu_batch(batch)))
                        batch = []
                    continue
                free.acquire()
                slot = sent % slots
                sent += 1
                base = slot * slot_size
                if event.rgb is not None:
                    view = np.frombuffer(buf, np.uint8, event.rgb.size, base)
                    view[:] = event.rgb.reshape(-1)
                if event.depth_m is not None:
                    dview = np.frombuffer(buf, np.float32, event.depth_m.size, base + rgb_bytes)
                    dview[:] = event.depth_m.reshape(-1)
                conn.send(
                    (
                        "frame",
                        slot,
                        event.stamp_ns,
                        event.rgb is not None,
                        event.depth_m is not None,
                        event.frame_id,
                        _imu_batch(batch) if batch else None,  # the samples before the frame
                    )
                )
                batch = []
                del event
                if truth_every > 0 and ground_truth and sent >= next_truth:
                    conn.send(("truth", log.pass_ground_truth()))
                    # each report is the whole ground truth so far: growing gaps keep their
                    # cost near linear in the log's length (about 40 ln(frames) reports)
                    next_truth = sent + max(truth_every, sent // TRUTH_GROWTH)
            if batch:
                conn.send(("imu", _imu_batch(batch)))
            view = dview = buf = None  # no export of the segment left: close works
            truth = log.pass_ground_truth() if ground_truth else None
            conn.send(("end", log.stats, truth))
    except VicoError as exc:
        with contextlib.suppress(Exception):
            conn.send(("error", type(exc).__name__, str(exc)))
    except BaseException as exc:  # report anything; the parent decides how loud
        with contextlib.suppress(Exception):
            text = "".join(traceback.format_exception_only(type(exc), exc)).strip()
            conn.send(("crash", type(exc).__name__, text))
    finally:
        view = dview = buf = None
        if shm is not None:
            with contextlib.suppress(Exception):
                shm.close()
        with contextlib.suppress(Exception):
            conn.close()


class ProcessEvents:
    """Iterate ``log.events(start_ns, end_ns, ...)`` decoded in a child process (see the module).

    After the iteration :attr:`stats` is the log's :class:`EventStats` of the pass and
    :meth:`pass_ground_truth` what ``log.pass_ground_truth()`` gives after it.
    """

    def __init__(
        self,
        log: Log,
        start_ns: int | None = None,
        end_ns: int | None = None,
        *,
        rgb: bool = True,
        depth: bool = True,
        imu: bool = True,
        ground_truth: bool = False,
        slots: int = 6,
        truth_every: int = 0,
    ) -> None:
        self.path = log.path
        if mp.current_process().daemon:
            msg = (
                f"{log.path}: a daemonic process (a multiprocessing.Pool or dask worker) cannot "
                "start a reader process; read in the thread"
            )
            raise LogError(msg)
        streams = log.sensor_streams()
        from .logs import StreamKind

        want_images = (rgb and streams.get(StreamKind.RGB) is not None) or (
            depth and streams.get(StreamKind.DEPTH) is not None
        )
        K = log.intrinsics() if want_images else None
        if want_images and K is None:
            raise log._error(
                "no camera_info for the image stream; vico needs the camera intrinsics"
            )
        self.intrinsics = K
        options = log.options
        if (
            depth
            and streams.get(StreamKind.DEPTH) is not None
            and options.depth_time_offset_s is None
        ):
            # measured once, here: the child pairs with it instead of measuring it again
            offset = log.depth_sync().offset_s
            options = dataclasses.replace(options, depth_time_offset_s=offset)
        self._rgb_bytes, depth_bytes = _slot_bytes(K) if K is not None else (0, 0)
        self._slot_size = max(1, self._rgb_bytes + depth_bytes)
        self.stats: EventStats | None = None
        self._truth: Trajectory | None = None
        self._truth_so_far: Trajectory | None = None
        self._unlinked = False  # whether the segment's name is removed (see the module)
        slots = max(1, slots)
        self._shm = SharedMemory(create=True, size=self._slot_size * slots)
        ctx = _context()
        forking = ctx.get_start_method() == "fork"
        if forking:
            # a forked child inherits the mapping: the name is not needed, so none is left for
            # a run killed with all its processes (SIGKILL leaves no one to unlink it)
            self._unlink()
        self._free = ctx.Semaphore(slots)
        receive, send = ctx.Pipe(duplex=False)
        self._conn: Connection = receive
        self._proc: BaseProcess = ctx.Process(
            target=_child,
            args=(
                str(log.path),
                options,
                (start_ns, end_ns),
                (rgb, depth, imu, ground_truth),
                self._shm if forking else self._shm.name,
                slots,
                self._slot_size,
                self._rgb_bytes,
                send,
                self._free,
                truth_every,
            ),
            daemon=True,
            name="vico-reader",
        )
        try:
            with opencv_idle():  # a forked child must not inherit OpenCV's workers' locks
                self._proc.start()
        except BaseException:
            self._release()
            raise
        send.close()
        self._done = False

    def pass_ground_truth(self) -> Trajectory | None:
        return self._truth

    def ground_truth_so_far(self) -> Trajectory | None:
        """During the pass: the ground truth the child had gathered at its last report (every
        ``truth_every`` frames; ``None`` before the first); after it, the whole of it."""
        return self._truth if self._done else self._truth_so_far

    def __iter__(self) -> Iterator[RGBDFrame | ImuSample]:
        from .memory import retained_heap

        try:
            with retained_heap():  # as Log.events: the frames' buffers are reused, not faulted in
                yield from self._events()
        finally:
            self.close()

    def _receive(self) -> Any:
        # A plain blocking read: the child holds the only write end of the pipe (the parent
        # closed its copy at the start), so a child that dies ends the read with EOFError.
        try:
            return self._conn.recv()
        except EOFError:
            self._proc.join(timeout=5.0)
            code = self._proc.exitcode
            raise LogError(f"{self.path}: the reader process died (exit code {code})") from None

    def _events(self) -> Iterator[RGBDFrame | ImuSample]:
        K = self.intrinsics
        buf = self._shm.buf
        assert buf is not None
        while True:
            msg = self._receive()
            if not self._unlinked:
                # a spawned child attached by name before its first message: the name is no
                # longer needed, and a segment without one goes away with its last mapping
                self._unlink()
            kind = msg[0]
            if kind == "imu":
                yield from _imu_samples(msg[1])
            elif kind == "frame":
                _, slot, stamp, has_rgb, has_depth, frame_id, imu = msg
                if imu is not None:
                    yield from _imu_samples(imu)
                assert K is not None
                base = slot * self._slot_size
                h, w = K.height, K.width
                rgb = (
                    np.frombuffer(buf, np.uint8, h * w * 3, base).reshape(h, w, 3).copy()
                    if has_rgb
                    else None
                )
                depth = (
                    np.frombuffer(buf, np.float32, h * w, base + self._rgb_bytes)
                    .reshape(h, w)
                    .copy()
                    if has_depth
                    else None
                )
                self._free.release()
                yield RGBDFrame(stamp, rgb, depth, K, frame_id)
            elif kind == "truth":
                self._truth_so_far = msg[1]
            elif kind == "end":
                self.stats, self._truth = msg[1], msg[2]
                self._done = True
                return
            elif kind == "error":
                cls = getattr(errors, msg[1], None)
                if not (isinstance(cls, type) and issubclass(cls, VicoError)):
                    cls = LogError
                raise cls(msg[2])
            else:
                raise LogError(f"{self.path}: the reader process failed: {msg[2]}")

    def close(self) -> None:
        """End the child and free the ring (idempotent)."""
        if self._proc.is_alive():
            if not self._done:
                self._proc.terminate()
            self._proc.join(timeout=5.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(timeout=5.0)
        self._release()

    def _unlink(self) -> None:
        self._unlinked = True
        shm = getattr(self, "_shm", None)
        if shm is not None:
            with contextlib.suppress(FileNotFoundError):
                shm.unlink()

    def _release(self) -> None:
        with contextlib.suppress(Exception):
            self._conn.close()
        shm = getattr(self, "_shm", None)
        if shm is not None:
            with contextlib.suppress(Exception):
                shm.close()
            if not getattr(self, "_unlinked", False):
                self._unlink()
            self._shm = None  # type: ignore[assignment]

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            if getattr(self, "_shm", None) is not None and sys is not None:
                self.close()
