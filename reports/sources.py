"""Reading what ``vico evaluate`` compares: TUM and KITTI pose files, ``estimates.parquet``, and logs.

KITTI files carry no stamps: a KITTI side takes the other side's stamps (index association),
which needs both to have the same number of poses; two KITTI files are stamped 0, 1, 2, ... s.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from vico.datasets.errors import EvaluationError, LogError
from vico.datasets.types import Trajectory

if TYPE_CHECKING:
    from vico.datasets.logs import LogOptions

from .estimates import EstimateTable, read_estimates_parquet

__all__ = ["Source", "SourceKind", "detect_kind", "load_pair", "load_source"]

_SEPARATOR = re.compile(r"[\s,]+")
_LOG_SUFFIXES = (".mcap", ".bag", ".db3")


class SourceKind(enum.StrEnum):
    TUM = "tum"  # "stamp_s x y z qx qy qz qw" lines
    KITTI = "kitti"  # 12 values of the 3x4 matrix per line, no stamps
    EUROC = "euroc"  # EuRoC / ASL CSV: "t_ns, x, y, z, qw, qx, qy, qz[, ...]"
    ESTIMATES = "estimates"  # estimates.parquet written by vico
    LOG = "log"  # any log vico reads (MCAP, ROS 1 bag, ROS 2 bag folder, TUM RGB-D folder)


@dataclass(frozen=True, eq=False)
class Source:
    """A trajectory read from ``path``: ``estimates`` holds the statuses and covariances of a
    ``estimates.parquet``; ``trajectory`` is the usable (non-``LOST``) poses."""

    path: Path
    kind: SourceKind
    trajectory: Trajectory
    estimates: EstimateTable | None = None
    topic: str | None = None

    def describe(self) -> str:
        what = f"{self.kind.value}" + (f" {self.topic}" if self.topic else "")
        n = len(self.trajectory)
        if n == 0:
            return f"{self.path} ({what}, no poses)"
        span = self.trajectory.duration_s
        return f"{self.path} ({what}, {n} poses, {span:.3f} s)"


def detect_kind(path: str | Path) -> SourceKind:
    """The kind of ``path``: by suffix or folder, else by the field count of its first pose line."""
    p = Path(path)
    if p.is_dir() or p.suffix.lower() in _LOG_SUFFIXES:
        return SourceKind.LOG
    if p.suffix.lower() == ".parquet":
        return SourceKind.ESTIMATES
    if p.suffix.lower() == ".csv":
        return SourceKind.EUROC
    try:
        with p.open(encoding="utf-8") as handle:
            for line in handle:
                text = line.strip()
                if not text or text.startswith("#"):
                    continue
                fields = len(_SEPARATOR.split(text))
                if fields == 8:
                    return SourceKind.TUM
                if fields == 12:
                    return SourceKind.KITTI
                msg = f"{p}: neither a TUM (8 fields: t x y z qx qy qz qw) nor a KITTI (12 fields) pose file; its first line has {fields} fields"
                raise LogError(msg)
    except FileNotFoundError:
        msg = f"{p}: no such file"
        raise LogError(msg) from None
    except (OSError, UnicodeDecodeError) as exc:
        msg = f"{p}: cannot read ({exc})"
        raise LogError(msg) from None
    msg = f"{p}: no poses in this file"
    raise LogError(msg)


def _read_log(
    path: Path,
    topic: str | None,
    frames: tuple[str, str] | None,
    log_options: LogOptions | None = None,
) -> Trajectory:
    from vico.datasets.logs import open_log

    with open_log(path, log_options) as log:
        if topic:
            return log.trajectory(topic, frames) if frames else log.trajectory(topic)
        truth = log.ground_truth()
    if truth is None:
        msg = f"{path}: this log has no ground truth; name the pose topic to compare"
        raise LogError(msg)
    return truth


def load_source(
    path: str | Path,
    topic: str | None = None,
    frames: tuple[str, str] | None = None,
    log_options: LogOptions | None = None,
    *,
    sort_stamps: bool = False,
) -> Source:
    """Read one side; ``topic`` (and ``frames = (parent, child)`` for ``tf``) selects a log's
    pose stream, and a log is opened with ``log_options``. ``sort_stamps`` sorts the poses of
    a TUM or KITTI file by stamp (stable) instead of refusing a stamp that goes backwards."""
    p = Path(path)
    if not p.exists():
        msg = f"{p}: no such file or folder"
        raise LogError(msg)
    kind = detect_kind(p)
    if topic is not None and kind is not SourceKind.LOG:
        msg = f"{p}: a topic ({topic!r}) only applies to logs, not to a {kind.value} file"
        raise LogError(msg)
    if kind is SourceKind.TUM:
        return Source(p, kind, Trajectory.read_tum(p, sort_stamps=sort_stamps))
    if kind is SourceKind.KITTI:
        return Source(p, kind, Trajectory.read_kitti(p, sort_stamps=sort_stamps))
    if kind is SourceKind.EUROC:
        return Source(p, kind, Trajectory.read_euroc(p, sort_stamps=sort_stamps))
    if kind is SourceKind.ESTIMATES:
        table = EstimateTable.from_dataframe(read_estimates_parquet(p), str(p))
        return Source(p, kind, table.trajectory(), table)
    return Source(p, kind, _read_log(p, topic, frames, log_options), topic=topic)


def _restamped(kitti: Source, other: Source) -> Source:
    n, m = len(kitti.trajectory), len(other.trajectory)
    if n != m:
        msg = (
            f"{kitti.path}: a KITTI file has no stamps, so its poses are matched by index; "
            f"it has {n} poses but {other.path} has {m}"
        )
        raise EvaluationError(msg)
    t = kitti.trajectory
    stamped = Trajectory(
        other.trajectory.stamps_ns,
        t.positions,
        t.quats_xyzw,
        duplicate_stamps=other.trajectory.duplicate_stamps,
    )
    return Source(kitti.path, kitti.kind, stamped)


def load_pair(
    reference: str | Path,
    estimate: str | Path,
    *,
    ref_topic: str | None = None,
    est_topic: str | None = None,
    ref_frames: tuple[str, str] | None = None,
    est_frames: tuple[str, str] | None = None,
    log_options: LogOptions | None = None,
    sort_stamps: bool = False,
) -> tuple[Source, Source]:
    """Read the reference and the estimate (a log side opened with ``log_options``); a KITTI
    side takes the other side's stamps. ``sort_stamps`` sorts a reference TUM/KITTI file by
    stamp (see :func:`load_source`)."""
    ref = load_source(reference, ref_topic, ref_frames, log_options, sort_stamps=sort_stamps)
    est = load_source(estimate, est_topic, est_frames, log_options)
    if ref.kind is SourceKind.KITTI and est.kind is not SourceKind.KITTI:
        ref = _restamped(ref, est)
    elif est.kind is SourceKind.KITTI and ref.kind is not SourceKind.KITTI:
        est = _restamped(est, ref)
    if len(ref.trajectory) == 0:
        msg = f"{ref.path}: the reference has no poses"
        raise EvaluationError(msg)
    if len(est.trajectory) == 0:
        msg = f"{est.path}: the estimate has no usable poses (all LOST or empty)"
        raise EvaluationError(msg)
    return ref, est
