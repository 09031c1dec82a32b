"""Reading ``.mcap`` files with the ``mcap`` library: ROS 2 (CDR) and ROS 1 encoded messages.

The summary section gives channels, message counts, the time range and the chunk index used
for time-range reads; metadata records carry vico's extras. ROS 2 messages are decoded by
``mcap-ros2-support`` (images by the zero-copy fast path of :mod:`vico.datasets.rosmsg`),
ROS 1 messages by rosbags' typesystem built from the schemas in the file.
"""

from __future__ import annotations

import contextlib
import heapq
import io
import os
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from functools import cached_property
from itertools import islice
from pathlib import Path
from queue import SimpleQueue
from typing import IO, Any

from mcap.reader import McapReader, NonSeekingReader, make_reader
from mcap.records import Channel, ChunkIndex, Schema
from mcap.summary import Summary

from .depth_sync import DepthSync
from .errors import LogError, VicoError, describe_exception
from .librealsense import split_ros1_image
from .logs import METADATA_SCENARIO, LogOptions
from .reader_ros import RawMessage, RosLog
from .rosmsg import (
    COMPRESSED_TYPES,
    IMAGE_TYPES,
    IMU_TYPES,
    normalize_msgtype,
    parse_cdr_camera_info,
    parse_cdr_compressed_image,
    parse_cdr_image,
    parse_cdr_imu,
    parse_cdr_pose_stamped,
    parse_cdr_tf_message,
)

__all__ = ["McapLog"]

_RECORD = struct.Struct("<BQ")  # opcode, record length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK = struct.Struct("<QQQI")  # message start/end time, uncompressed size, uncompressed crc
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_MAX_CHUNK = 4 * 2**30  # the mcap library's record size limit

#: Fixed-layout ROS 2 types parsed by vico's own CDR readers (several times faster per message
#: than the generic decoder, which also parses the schema text first: 30 ms per type).
_CDR_FAST: dict[str, Callable[[bytes | memoryview], Any]] = {
    "geometry_msgs/msg/PoseStamped": parse_cdr_pose_stamped,
    "tf2_msgs/msg/TFMessage": parse_cdr_tf_message,
    "sensor_msgs/msg/CameraInfo": parse_cdr_camera_info,
}


def background_priority() -> None:
    """Put the calling thread at idle priority: it runs only on time no thread of normal
    priority wants (Linux ``SCHED_IDLE``, else the thread's lowest ``nice``; on other systems,
    where a nice would apply to the whole process, nothing changes). Lowering needs no
    privilege."""
    tid = threading.get_native_id()
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_IDLE"):
        try:
            os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))
            return
        except OSError:
            pass
    if sys.platform == "linux":  # a thread id's nice applies to that thread alone
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, tid, 19)


class _BackgroundLoader:
    """One daemon thread at idle priority that runs ``load(index)`` for submitted indices, in
    order, skipping cancelled ones. ``close()`` does not wait: the thread ends after the chunk
    it is on (a starved thread must not hold up the reader's caller or the interpreter's
    exit, and what it still loads is dropped)."""

    def __init__(self, load: Callable[[ChunkIndex], tuple[ChunkIndex, memoryview]]) -> None:
        self._load = load
        self._tasks: SimpleQueue[tuple[ChunkIndex, Future[Any]] | None] = SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="vico-mcap", daemon=True)
        self._thread.start()

    def submit(self, index: ChunkIndex) -> Future[tuple[ChunkIndex, memoryview]]:
        future: Future[tuple[ChunkIndex, memoryview]] = Future()
        self._tasks.put((index, future))
        return future

    def close(self) -> None:
        self._tasks.put(None)

    def _run(self) -> None:
        background_priority()
        while (task := self._tasks.get()) is not None:
            index, future = task
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(self._load(index))
            except BaseException as exc:  # handed to the caller, who raises it
                future.set_exception(exc)


def _first(item: tuple[int, int, memoryview]) -> int:
    return item[0]


class McapLog(RosLog):
    """An MCAP file of ROS 1 or ROS 2 messages."""

    format = "MCAP"

    def __init__(self, path: Path, options: LogOptions) -> None:
        super().__init__(path, options)
        try:
            self._file: IO[bytes] = path.open("rb")
        except OSError as exc:
            raise self._error(f"cannot open ({exc.strerror})") from None
        try:
            self._reader: McapReader = make_reader(self._file)
            summary = self._reader.get_summary()
        except Exception as exc:
            self._file.close()
            raise self._error(
                f"not a valid MCAP file, truncated or corrupt ({describe_exception(exc)})"
            ) from None
        if summary is None:
            summary = self._scan_summary()
        self._summary: Summary = summary
        self._fd = self._file.fileno()
        self._decoders: dict[int, Callable[[bytes | memoryview], Any] | None] = {}
        # the last chunk a pass opened with: the first-message reads of opening a log (camera
        # info, first colour, first depth) usually all start in the same chunk
        self._opening: tuple[int, tuple[ChunkIndex, memoryview]] | None = None
        self._load_rate = 0.0  # seconds per decompressed byte, from the caller's loads

    def _scan_summary(self) -> Summary:
        """Build channel, schema and count tables by reading a file that has no summary section."""
        summary = Summary()
        counts: dict[int, int] = {}
        start, end = None, None
        self._file.seek(0, io.SEEK_SET)
        try:
            for schema, channel, message in NonSeekingReader(self._file).iter_messages(
                log_time_order=False
            ):
                summary.channels[channel.id] = channel
                if schema is not None:
                    summary.schemas[schema.id] = schema
                counts[channel.id] = counts.get(channel.id, 0) + 1
                start = message.log_time if start is None else min(start, message.log_time)
                end = message.log_time if end is None else max(end, message.log_time)
        except Exception as exc:
            self._file.close()
            raise self._error(f"truncated or corrupt MCAP ({describe_exception(exc)})") from None
        from mcap.records import Statistics

        summary.statistics = Statistics(
            message_count=sum(counts.values()),
            schema_count=len(summary.schemas),
            channel_count=len(summary.channels),
            attachment_count=0,
            metadata_count=0,
            chunk_count=0,
            message_start_time=start or 0,
            message_end_time=end or 0,
            channel_message_counts=counts,
        )
        return summary

    def close(self) -> None:
        if not self._closed:
            self._file.close()
        self._opening = None
        super().close()

    # -- tables
    def _channel_type(self, channel: Channel) -> str:
        schema = self._summary.schemas.get(channel.schema_id)
        return normalize_msgtype(schema.name) if schema is not None else ""

    def _raw_topics(self) -> list[tuple[str, str, int]]:
        stats = self._summary.statistics
        counts = stats.channel_message_counts if stats is not None else {}
        by_topic: dict[str, tuple[str, int]] = {}
        for cid, channel in sorted(self._summary.channels.items()):
            msgtype = self._channel_type(channel)
            _, count = by_topic.get(channel.topic, (msgtype, 0))
            by_topic[channel.topic] = (msgtype, count + counts.get(cid, 0))
        return [(topic, t, c) for topic, (t, c) in sorted(by_topic.items())]

    def time_range_ns(self) -> tuple[int, int]:
        stats = self._summary.statistics
        if stats is not None and stats.message_count:
            return self._log_range_to_stamps(
                int(stats.message_start_time), int(stats.message_end_time)
            )
        chunks = self._summary.chunk_indexes
        if chunks:
            return self._log_range_to_stamps(
                min(c.message_start_time for c in chunks), max(c.message_end_time for c in chunks)
            )
        return 0, 0

    @cached_property
    def _metadata(self) -> dict[str, dict[str, str]]:
        out: dict[str, dict[str, str]] = {}
        try:
            for record in self._reader.iter_metadata():
                out[record.name] = dict(record.metadata)
        except Exception as exc:
            raise self._error(f"corrupt MCAP metadata ({describe_exception(exc)})") from None
        return out

    def metadata(self) -> dict[str, dict[str, str]]:
        self._check_open()
        return self._metadata

    def colour_readout(self) -> tuple[float | None, str]:
        """0 for vico's renders (every pixel of an image is drawn at its stamp's pose)."""
        if "generator" in self.metadata().get(METADATA_SCENARIO, {}):
            return 0.0, "vico's renderer (a global shutter)"
        return super().colour_readout()

    def depth_readout(self) -> tuple[float | None, str]:
        """0 for vico's renders (every pixel of an image is drawn at its stamp's pose)."""
        if "generator" in self.metadata().get(METADATA_SCENARIO, {}):
            return 0.0, "vico's renderer (a global shutter)"
        return super().depth_readout()

    def _depth_sync_known(self) -> DepthSync | None:
        """vico's renders draw colour and depth of a frame at one stamp's pose."""
        if "generator" in self.metadata().get(METADATA_SCENARIO, {}):
            return DepthSync(0.0, "vico's renderer (one synchronized capture)")
        return None

    # -- decoding
    def _decoder(self, channel: Channel) -> Callable[[bytes | memoryview], Any]:
        cached = self._decoders.get(channel.id, False)
        if cached is not False:
            if cached is None:
                raise self._unsupported(channel)
            return cached  # type: ignore[return-value]
        schema = self._summary.schemas.get(channel.schema_id)
        decoder: Callable[[bytes | memoryview], Any] | None = None
        msgtype = self._channel_type(channel)
        if schema is not None and channel.message_encoding == "cdr":
            if msgtype in IMAGE_TYPES:
                decoder = parse_cdr_image
            elif msgtype in COMPRESSED_TYPES:
                decoder = parse_cdr_compressed_image
            elif msgtype in IMU_TYPES:
                decoder = parse_cdr_imu
            elif msgtype in _CDR_FAST:
                decoder = _CDR_FAST[msgtype]
            else:
                decoder = self._ros2_decoder(schema)
        elif schema is not None and channel.message_encoding == "ros1":
            decoder = self._ros1_decoder(schema, msgtype)
        self._decoders[channel.id] = decoder
        if decoder is None:
            raise self._unsupported(channel)
        return decoder

    def _unsupported(self, channel: Channel) -> LogError:
        return self._error(
            f"topic {channel.topic!r} uses message encoding {channel.message_encoding!r}; "
            "vico reads ROS 1 and ROS 2 (CDR) messages"
        )

    def _ros2_decoder(self, schema: Schema) -> Callable[[bytes | memoryview], Any]:
        from mcap_ros2.decoder import DecoderFactory

        try:
            decode = DecoderFactory().decoder_for("cdr", schema)
        except Exception as exc:
            raise self._error(
                f"cannot parse the schema of {schema.name!r} ({describe_exception(exc)})"
            ) from None
        if decode is None:
            raise self._error(f"no CDR decoder for schema {schema.name!r}")
        return lambda data: decode(bytes(data))

    def _ros1_decoder(self, schema: Schema, msgtype: str) -> Callable[[bytes | memoryview], Any]:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        store = get_typestore(Stores.EMPTY)
        try:
            store.register(get_types_from_msg(schema.data.decode("utf-8"), msgtype))
        except Exception as exc:
            raise self._error(
                f"cannot parse the ROS 1 schema of {schema.name!r} ({describe_exception(exc)})"
            ) from None
        if msgtype in IMAGE_TYPES and self._rs_images:  # newer librealsense writers' trailer
            return lambda data: store.deserialize_ros1(bytes(split_ros1_image(data)[0]), msgtype)
        return lambda data: store.deserialize_ros1(bytes(data), msgtype)

    def decoding_is_heavy(self) -> bool:
        """As :meth:`RosLog.decoding_is_heavy`, and also when the chunks are compressed: a
        640x480 frame of raw images is about 1.5 MB to decompress (2.4 ms with zstd here),
        half of what a marker localizer takes per frame, and a reader process takes that
        decompression, the parsing and the pairing off the localizer's core (measured in
        ``benchmarks/reader_process.py``)."""
        if any(c.compression for c in self._summary.chunk_indexes):  # "" is uncompressed
            return True
        return super().decoding_is_heavy()

    def _iter_decoded(
        self, topics: list[str], start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[RawMessage]:
        self._check_open()
        if not topics:
            return
        wanted = set(topics)
        channels = {cid: ch for cid, ch in self._summary.channels.items() if ch.topic in wanted}
        types = {cid: self._channel_type(ch) for cid, ch in channels.items()}
        decoders = {cid: self._decoder(ch) for cid, ch in channels.items()}
        if self._summary.chunk_indexes:
            messages: Iterator[tuple[int, int, bytes | memoryview]] = self._iter_chunks(
                set(channels), start_ns, end_ns
            )
        else:
            messages = self._iter_unindexed(wanted, start_ns, end_ns)
        try:
            for cid, log_time, data in messages:
                try:
                    decoded = decoders[cid](data)
                except VicoError as exc:
                    raise self._error(f"{channels[cid].topic}: {exc}") from None
                except Exception as exc:
                    raise self._error(
                        f"{channels[cid].topic}: cannot decode message at {log_time} ns ({describe_exception(exc)})"
                    ) from None
                yield channels[cid].topic, types[cid], log_time, decoded
        except VicoError:
            raise
        except Exception as exc:
            raise self._error(f"truncated or corrupt MCAP ({describe_exception(exc)})") from None

    def _iter_unindexed(
        self, topics: set[str], start_ns: int | None, end_ns: int | None
    ) -> Iterator[tuple[int, int, bytes | memoryview]]:
        """Messages through the mcap library (files without a chunk index)."""
        for _, channel, message in self._reader.iter_messages(
            topics=list(topics), log_time_order=True, starting_at=start_ns, ending_at=end_ns
        ):
            yield channel.id, int(message.log_time), message.data

    def _iter_chunks(
        self, channel_ids: set[int], start_ns: int | None, end_ns: int | None
    ) -> Iterator[tuple[int, int, memoryview]]:
        """Messages of ``channel_ids`` in log-time order, straight from the chunk index.

        The order is the mcap library's (log time, then chunk offset, then position in the
        chunk). Chunks are read and decompressed one or two ahead in a worker thread (file
        reads and zstd/lz4 release the GIL, so this overlaps the decoding of the current
        chunk), and records are split with ``struct`` over a memoryview of the decompressed
        data, several times cheaper per message than the library's record objects.
        """
        lo = -1 if start_ns is None else start_ns
        hi = 2**64 if end_ns is None else end_ns
        chunks = sorted(
            (
                c
                for c in self._summary.chunk_indexes
                if c.message_end_time >= lo
                and c.message_start_time <= hi
                and (
                    not c.message_index_offsets
                    or not channel_ids.isdisjoint(c.message_index_offsets)
                )
            ),
            key=lambda c: (c.message_start_time, c.chunk_start_offset),
        )
        loaded = self._prefetch_chunks(chunks)
        heap: list[tuple[int, int, int, int, memoryview]] = []
        opened = 0
        while True:
            # open every chunk that starts no later than the earliest pending message
            while opened < len(chunks) and (
                not heap or chunks[opened].message_start_time <= heap[0][0]
            ):
                index, records = next(loaded)
                offset = index.chunk_start_offset
                for position, (log_time, cid, data) in enumerate(
                    self._split_records(records, channel_ids, lo, hi)
                ):
                    heapq.heappush(heap, (log_time, offset, position, cid, data))
                opened += 1
            if not heap:
                return
            log_time, _, _, cid, data = heapq.heappop(heap)
            yield cid, log_time, data

    def _prefetch_chunks(self, chunks: list[ChunkIndex]) -> Iterator[tuple[ChunkIndex, memoryview]]:
        """The decompressed records of ``chunks`` in order, loaded up to two ahead.

        The first chunk is loaded in the caller's thread and the worker starts only when a
        second is asked for: a read of a stream's first message (``vico inspect``, the first
        frame) decompresses one chunk, not three. That first chunk is kept until a pass starts
        from another one, so the reads of one stream's first message after another's reuse it.

        The worker runs at idle priority (:func:`background_priority`): it decompresses on the
        time the caller's threads leave free, instead of taking a core from a localizer whose
        OpenCV threads use both (on 2 cores, ``timing.fps`` against the localizer alone, median of
        eight and six paired runs of the 20 s handheld log: marker-ekf -13 % and marker-ekf-imu
        -11.5 % with a worker at normal priority, -4 % for both at idle priority). A worker that gets no time (a busy
        machine) cannot stall the caller: a chunk the worker has not started is loaded in the
        caller's thread, and one it started but has not finished within twice the time the
        caller's own last load would take for its size, plus 5 ms, is loaded there too (the
        worker's copy is dropped)."""
        upcoming = iter(chunks)
        first = next(upcoming, None)
        if first is None:
            return
        if self._opening is None or self._opening[0] != first.chunk_start_offset:
            self._opening = (first.chunk_start_offset, self._timed_load(first))
        yield self._opening[1]
        worker = _BackgroundLoader(self._load_chunk)
        pending: deque[tuple[ChunkIndex, Future[tuple[ChunkIndex, memoryview]]]] = deque()
        try:
            for index in islice(upcoming, 2):
                pending.append((index, worker.submit(index)))
            while pending:
                index, done = pending.popleft()
                following = next(upcoming, None)
                if following is not None:
                    pending.append((following, worker.submit(following)))
                yield self._collect(index, done)
        finally:
            for _, future in pending:
                future.cancel()
            worker.close()

    def _collect(
        self, index: ChunkIndex, future: Future[tuple[ChunkIndex, memoryview]]
    ) -> tuple[ChunkIndex, memoryview]:
        """The worker's load of ``index``, or the caller's own when the worker is behind."""
        if future.cancel():  # not started: the worker is behind
            return self._timed_load(index)
        budget = 2.0 * self._load_rate * max(index.uncompressed_size, 1) + 0.005
        try:
            return future.result(timeout=budget)
        except FutureTimeout:
            return self._timed_load(index)

    def _timed_load(self, index: ChunkIndex) -> tuple[ChunkIndex, memoryview]:
        """:meth:`_load_chunk` in the caller's thread, its speed kept for the worker's budget."""
        t0 = time.perf_counter()
        loaded = self._load_chunk(index)
        self._load_rate = (time.perf_counter() - t0) / max(index.uncompressed_size, 1)
        return loaded

    def _load_chunk(self, index: ChunkIndex) -> tuple[ChunkIndex, memoryview]:
        """Read one chunk record with ``pread`` (no shared file position) and decompress it."""
        data = memoryview(os.pread(self._fd, index.chunk_length, index.chunk_start_offset))
        if len(data) < 9 + 28 + 4 or data[0] != _OP_CHUNK:
            raise self._error(f"no chunk record at offset {index.chunk_start_offset}")
        _, _, uncompressed_size, _ = _CHUNK.unpack_from(data, 9)
        pos = 9 + _CHUNK.size
        (n,) = _U32.unpack_from(data, pos)
        compression = bytes(data[pos + 4 : pos + 4 + n]).decode("ascii", errors="replace")
        pos += 4 + n
        (n_records,) = _U64.unpack_from(data, pos)
        pos += 8
        records = data[pos : pos + n_records]
        if len(records) != n_records:
            raise self._error(f"chunk at offset {index.chunk_start_offset} is truncated")
        if uncompressed_size > _MAX_CHUNK:
            raise self._error(
                f"chunk at offset {index.chunk_start_offset} claims {uncompressed_size} bytes"
            )
        if compression == "zstd":
            import zstandard

            return index, memoryview(
                zstandard.ZstdDecompressor().decompress(records, max_output_size=uncompressed_size)
            )
        if compression == "lz4":
            import lz4.frame

            return index, memoryview(lz4.frame.decompress(records))
        if compression == "":
            return index, records
        raise self._error(f"unsupported chunk compression {compression!r}")

    def _split_records(
        self, view: memoryview, channel_ids: set[int], lo: int, hi: int
    ) -> list[tuple[int, int, memoryview]]:
        """``(log_time, channel id, data)`` of the wanted messages of one chunk, in file order.

        ``data`` are views into the decompressed chunk (no copies); whoever keeps decoded
        pixels past the chunk must own them (the reader copies zero-copy colour images).
        """
        end = len(view)
        out: list[tuple[int, int, memoryview]] = []
        pos = 0
        while pos < end:
            opcode, length = _RECORD.unpack_from(view, pos)
            body = pos + _RECORD.size
            pos = body + length
            if pos > end:
                raise self._error("a chunk holds a truncated record")
            if opcode == _OP_MESSAGE:
                cid, _, log_time, _ = _MESSAGE.unpack_from(view, body)
                if cid in channel_ids and lo <= log_time <= hi:
                    out.append((log_time, cid, view[body + _MESSAGE.size : pos]))
        out.sort(key=_first)  # stable: equal log times keep their file order
        return out
