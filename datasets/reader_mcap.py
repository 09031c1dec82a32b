"""Reading ``.mcap`` files with the ``mcap`` library: ROS 2 (CDR) and ROS 1 encoded messages.

The summary section gives channels, message counts, the time range and the chunk index used
for time-range reads; metadata records carry vico's extras. ROS 2 messages are decoded by
``mcap-ros2-support`` (images by the zero-copy fast path of :mod:`vico.datasets.rosmsg`),
ROS 1 messages by rosbags' typesystem built from the schemas in the file.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Iterator
from functools import cached_property
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.reader import McapReader, NonSeekingReader, make_reader
from mcap.records import Channel, Schema
from mcap.summary import Summary

from .errors import LogError, VicoError
from .logs import LogOptions
from .reader_ros import RawMessage, RosLog
from .rosmsg import (
    COMPRESSED_TYPES,
    IMAGE_TYPES,
    IMU_TYPES,
    normalize_msgtype,
    parse_cdr_compressed_image,
    parse_cdr_image,
    parse_cdr_imu,
)

__all__ = ["McapLog"]


def _describe(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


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
                f"not a valid MCAP file, truncated or corrupt ({_describe(exc)})"
            ) from None
        if summary is None:
            summary = self._scan_summary()
        self._summary: Summary = summary
        self._decoders: dict[int, Callable[[bytes | memoryview], Any] | None] = {}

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
            raise self._error(f"truncated or corrupt MCAP ({_describe(exc)})") from None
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
            return int(stats.message_start_time), int(stats.message_end_time)
        chunks = self._summary.chunk_indexes
        if chunks:
            return min(c.message_start_time for c in chunks), max(
                c.message_end_time for c in chunks
            )
        return 0, 0

    @cached_property
    def _metadata(self) -> dict[str, dict[str, str]]:
        out: dict[str, dict[str, str]] = {}
        try:
            for record in self._reader.iter_metadata():
                out[record.name] = dict(record.metadata)
        except Exception as exc:
            raise self._error(f"corrupt MCAP metadata ({_describe(exc)})") from None
        return out

    def metadata(self) -> dict[str, dict[str, str]]:
        self._check_open()
        return self._metadata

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
                f"cannot parse the schema of {schema.name!r} ({_describe(exc)})"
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
                f"cannot parse the ROS 1 schema of {schema.name!r} ({_describe(exc)})"
            ) from None
        return lambda data: store.deserialize_ros1(bytes(data), msgtype)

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
        try:
            messages = self._reader.iter_messages(
                topics=list(wanted),
                log_time_order=True,
                starting_at=start_ns,
                ending_at=end_ns,
            )
            for _, channel, message in messages:
                cid = channel.id
                try:
                    decoded = decoders[cid](message.data)
                except VicoError as exc:
                    raise self._error(f"{channel.topic}: {exc}") from None
                except Exception as exc:
                    raise self._error(
                        f"{channel.topic}: cannot decode message at {message.log_time} ns ({_describe(exc)})"
                    ) from None
                yield channel.topic, types[cid], int(message.log_time), decoded
        except VicoError:
            raise
        except (McapError, Exception) as exc:
            raise self._error(f"truncated or corrupt MCAP ({_describe(exc)})") from None
