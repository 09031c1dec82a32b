"""Reading ROS 1 ``.bag`` files and ROS 2 bag folders (sqlite3 or mcap storage) through rosbags' ``AnyReader``."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .errors import VicoError, describe_exception
from .librealsense import split_ros1_image
from .logs import LogOptions
from .reader_ros import RawMessage, RosLog
from .rosmsg import (
    COMPRESSED_TYPES,
    IMAGE_TYPES,
    IMU_TYPES,
    parse_cdr_compressed_image,
    parse_cdr_image,
    parse_cdr_imu,
)

__all__ = ["RosbagLog"]


class RosbagLog(RosLog):
    """A ROS 1 bag file or a ROS 2 bag folder."""

    format = "ROS bag"

    def __init__(self, path: Path, options: LogOptions) -> None:
        super().__init__(path, options)
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        self.kind = "ROS 2 bag" if path.is_dir() else "ROS 1 bag"
        try:
            self._reader: Any = AnyReader(
                [path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)
            )
            self._reader.open()
        except Exception as exc:
            raise self._error(
                f"not a readable ROS bag, truncated or corrupt ({describe_exception(exc)})"
            ) from None
        self._ros2 = bool(getattr(self._reader, "is2", path.is_dir()))

    def close(self) -> None:
        if not self._closed:
            with contextlib.suppress(Exception):
                self._reader.close()
        super().close()

    def _raw_topics(self) -> list[tuple[str, str, int]]:
        out = []
        for name, info in sorted(self._reader.topics.items()):
            out.append((name, str(info.msgtype), int(info.msgcount)))
        return out

    def time_range_ns(self) -> tuple[int, int]:
        return self._log_range_to_stamps(int(self._reader.start_time), int(self._reader.end_time))

    def _iter_decoded(
        self, topics: list[str], start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[RawMessage]:
        self._check_open()
        wanted = set(topics)
        connections = [c for c in self._reader.connections if c.topic in wanted]
        if not connections:
            return
        stop = None if end_ns is None else end_ns + 1
        try:
            for conn, timestamp, raw in self._reader.messages(
                connections=connections, start=start_ns, stop=stop
            ):
                msgtype = str(conn.msgtype)
                try:
                    if self._ros2 and msgtype in IMAGE_TYPES:
                        decoded: Any = parse_cdr_image(raw)
                    elif self._ros2 and msgtype in COMPRESSED_TYPES:
                        decoded = parse_cdr_compressed_image(raw)
                    elif self._ros2 and msgtype in IMU_TYPES:
                        decoded = parse_cdr_imu(raw)
                    elif msgtype in IMAGE_TYPES and self._rs_images:
                        body = split_ros1_image(raw)[0]  # newer writers append depth units
                        decoded = self._reader.deserialize(bytes(body), msgtype)
                    else:
                        decoded = self._reader.deserialize(raw, msgtype)
                except VicoError as exc:
                    raise self._error(f"{conn.topic}: {exc}") from None
                except Exception as exc:
                    raise self._error(
                        f"{conn.topic}: cannot decode message at {timestamp} ns ({describe_exception(exc)})"
                    ) from None
                yield conn.topic, msgtype, int(timestamp), decoded
        except VicoError:
            raise
        except Exception as exc:
            raise self._error(f"truncated or corrupt bag ({describe_exception(exc)})") from None
