"""A stream of :class:`PoseEstimate` as column arrays, a pandas DataFrame and ``estimates.parquet``.

Columns: ``stamp_ns, status, x, y, z, qx, qy, qz, qw`` (NaN for ``LOST``), the 21 upper-triangle
covariance entries ``cov_00 cov_01 ... cov_55`` (row-major, NaN when there is no covariance) and
``vx vy vz wx wy wz`` (NaN when there is no velocity). Poses are ``T_world_cam``.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vico.datasets.errors import DataError, LogError
from vico.datasets.geometry import poses_from_pq, rotmat_to_quat
from vico.datasets.types import QUAT_NORM_TOLERANCE, PoseEstimate, Status, Trajectory

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "COVARIANCE_COLUMNS",
    "ESTIMATE_COLUMNS",
    "POSE_COLUMNS",
    "PROCESSING_COLUMN",
    "VELOCITY_COLUMNS",
    "EstimateTable",
    "estimates_from_dataframe",
    "estimates_to_dataframe",
    "read_estimates_columns",
    "read_estimates_parquet",
    "write_estimates_parquet",
]

F64 = NDArray[np.float64]

POSE_COLUMNS: tuple[str, ...] = ("x", "y", "z", "qx", "qy", "qz", "qw")
_UPPER = np.triu_indices(6)
COVARIANCE_COLUMNS: tuple[str, ...] = tuple(f"cov_{i}{j}" for i, j in zip(*_UPPER, strict=True))
VELOCITY_COLUMNS: tuple[str, ...] = ("vx", "vy", "vz", "wx", "wy", "wz")
ESTIMATE_COLUMNS: tuple[str, ...] = (
    "stamp_ns",
    "status",
    *POSE_COLUMNS,
    *COVARIANCE_COLUMNS,
    *VELOCITY_COLUMNS,
)
#: Optional column of ``estimates.parquet``: the seconds the localizer took for each frame.
PROCESSING_COLUMN = "processing_s"
_STATUS_VALUES = tuple(s.value for s in Status)
_PARQUET_SCHEMA_TAG = b"vico.estimates/1"
#: Largest ``|R^T R - I|`` of an estimate's rotation that is accepted.
_ROTATION_TOLERANCE = 1e-6


@dataclass(frozen=True, eq=False)
class EstimateTable:
    """Column arrays of ``N`` estimates, validated.

    ``stamps_ns`` strictly increasing ``int64 (N,)``; ``status`` ``(N,)`` strings of
    :class:`Status`; ``positions (N, 3)`` [m] and ``quats_xyzw (N, 4)`` of ``T_world_cam`` (NaN
    rows for ``LOST``); ``covariance (N, 6, 6)`` over ``[position xyz, rotation xyz]`` with the
    rotation as a right (body) perturbation ``R_true = R_est exp(delta)``, NaN when absent;
    ``velocity (N, 6)`` ``(v [m/s], omega [rad/s])`` in the world frame, NaN when absent.
    """

    stamps_ns: NDArray[np.int64]
    status: NDArray[np.str_]
    positions: F64
    quats_xyzw: F64
    covariance: F64
    velocity: F64

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])

    # -- construction
    @classmethod
    def from_estimates(cls, estimates: Iterable[PoseEstimate]) -> EstimateTable:
        """From a sequence of :class:`PoseEstimate` (one Python pass to gather, then vectorised)."""
        items = list(estimates)
        n = len(items)
        stamps = np.fromiter((int(e.stamp_ns) for e in items), dtype=np.int64, count=n)
        status = np.array([Status(e.status).value for e in items], dtype="<U9").reshape(n)
        positions = np.full((n, 3), np.nan)
        quats = np.full((n, 4), np.nan)
        if n:
            T = np.stack([np.asarray(e.T_world_cam, dtype=float) for e in items])
            if T.shape[1:] != (4, 4):
                msg = f"estimates: T_world_cam must be 4x4, got {T.shape[1:]}"
                raise DataError(msg)
            lost = status == Status.LOST.value
            usable = ~lost & np.isfinite(T).all(axis=(1, 2))
            bad = np.flatnonzero(~lost & ~usable)
            if bad.size:
                i = int(bad[0])
                msg = f"estimates: NaN pose at estimate {i} (stamp {stamps[i]} ns) whose status is {status[i]}"
                raise DataError(msg)
            R = T[usable, :3, :3]
            err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2), initial=0.0)
            det = np.linalg.det(R)
            bad = np.flatnonzero((err > _ROTATION_TOLERANCE) | (det < 0))
            if bad.size:
                i = int(np.flatnonzero(usable)[bad[0]])
                msg = f"estimates: the rotation of estimate {i} (stamp {stamps[i]} ns) is not a rotation (|R^T R - I| = {err[bad[0]]:.3g}, det {det[bad[0]]:.3g})"
                raise DataError(msg)
            positions[usable] = T[usable, :3, 3]
            quats[usable] = rotmat_to_quat(R)
        covariance = np.full((n, 6, 6), np.nan)
        velocity = np.full((n, 6), np.nan)
        for i, e in enumerate(items):
            if e.covariance is not None:
                covariance[i] = np.asarray(e.covariance, dtype=float).reshape(6, 6)
            if e.velocity is not None:
                v, w = e.velocity
                velocity[i, :3] = np.asarray(v, dtype=float).reshape(3)
                velocity[i, 3:] = np.asarray(w, dtype=float).reshape(3)
        return cls._checked(stamps, status, positions, quats, covariance, velocity, "estimates")

    @classmethod
    def from_trajectory(
        cls, trajectory: Trajectory, status: Status = Status.TRACKING
    ) -> EstimateTable:
        """Every pose of ``trajectory`` as an estimate with ``status``, no covariance or velocity."""
        n = len(trajectory)
        return cls._checked(
            trajectory.stamps_ns.copy(),
            np.full(n, Status(status).value, dtype="<U9"),
            np.array(trajectory.positions, dtype=float),
            np.array(trajectory.quats_xyzw, dtype=float),
            np.full((n, 6, 6), np.nan),
            np.full((n, 6), np.nan),
            "trajectory",
        )

    @classmethod
    def from_dataframe(cls, frame: pd.DataFrame, source: str = "estimates") -> EstimateTable:
        """From the estimates DataFrame; covariance and velocity columns may be absent (NaN)."""
        return cls._from_getters(
            list(frame.columns),
            len(frame),
            lambda: frame["stamp_ns"].to_numpy(dtype=np.int64),
            lambda: np.asarray(frame["status"].astype(str).to_numpy(), dtype="<U9"),
            lambda i: frame["status"].iloc[i],
            lambda c: frame[c].to_numpy(dtype=np.float64, na_value=np.nan),
            source,
        )

    @classmethod
    def from_columns(
        cls, columns: Mapping[str, ArrayLike], source: str = "estimates"
    ) -> EstimateTable:
        """From the estimates table as columns (name -> 1-D array, e.g. a
        :class:`~vico.reports.tables.Columns` read from parquet), checked as
        :meth:`from_dataframe` checks the DataFrame."""
        arrays = {str(c): np.asarray(v) for c, v in columns.items()}
        lengths = {len(a) for a in arrays.values()}
        if len(lengths) > 1:
            msg = f"{source}: the estimates columns differ in length ({sorted(lengths)})"
            raise DataError(msg)

        def stamps() -> NDArray[np.int64]:
            raw = arrays["stamp_ns"]
            if raw.dtype.kind not in "iuf" or (
                raw.dtype.kind == "f" and not np.isfinite(raw).all()
            ):
                raise ValueError(raw.dtype)
            return raw.astype(np.int64)

        return cls._from_getters(
            list(arrays),
            lengths.pop() if lengths else 0,
            stamps,
            lambda: np.asarray(arrays["status"].astype(str), dtype="<U9"),
            lambda i: arrays["status"][i : i + 1].tolist()[0],  # as Python, for its repr
            lambda c: np.asarray(arrays[c], dtype=np.float64),
            source,
        )

    @classmethod
    def _from_getters(
        cls,
        names: Sequence[str],
        n: int,
        stamps_ns: Callable[[], NDArray[np.int64]],
        statuses: Callable[[], NDArray[np.str_]],
        raw_status: Callable[[int], Any],
        floats_of: Callable[[str], F64],
        source: str,
    ) -> EstimateTable:
        missing = [c for c in ("stamp_ns", "status", *POSE_COLUMNS) if c not in names]
        if missing:
            msg = f"{source}: the estimates table lacks columns {missing}"
            raise DataError(msg)
        try:
            stamps = stamps_ns()
        except (TypeError, ValueError):
            msg = f"{source}: column stamp_ns must hold integer nanoseconds"
            raise DataError(msg) from None
        status = statuses()
        unknown = np.flatnonzero(~np.isin(status, _STATUS_VALUES))
        if unknown.size:
            i = int(unknown[0])
            msg = f"{source}: row {i} has status {raw_status(i)!r} (valid: {', '.join(_STATUS_VALUES)})"
            raise DataError(msg)

        def floats(columns: Sequence[str]) -> F64:
            out = np.full((n, len(columns)), np.nan)
            for k, c in enumerate(columns):
                if c in names:
                    try:
                        out[:, k] = floats_of(c)
                    except (TypeError, ValueError):
                        msg = f"{source}: column {c} must hold numbers"
                        raise DataError(msg) from None
            return out

        pose = floats(POSE_COLUMNS)
        upper = floats(COVARIANCE_COLUMNS)
        covariance = np.full((n, 6, 6), np.nan)
        covariance[:, _UPPER[0], _UPPER[1]] = upper
        covariance[:, _UPPER[1], _UPPER[0]] = upper
        velocity = floats(VELOCITY_COLUMNS)
        return cls._checked(stamps, status, pose[:, :3], pose[:, 3:], covariance, velocity, source)

    @classmethod
    def _checked(
        cls,
        stamps: NDArray[np.int64],
        status: NDArray[np.str_],
        positions: F64,
        quats: F64,
        covariance: F64,
        velocity: F64,
        source: str,
    ) -> EstimateTable:
        n = stamps.shape[0]
        if n > 1:
            steps = np.diff(stamps)
            if (steps <= 0).any():
                i = int(np.flatnonzero(steps <= 0)[0]) + 1
                msg = f"{source}: stamps are not strictly increasing at estimate {i} ({stamps[i - 1]} then {stamps[i]} ns)"
                raise DataError(msg)
        lost = status == Status.LOST.value
        finite = np.isfinite(positions).all(axis=1) & np.isfinite(quats).all(axis=1)
        bad = np.flatnonzero(~lost & ~finite)
        if bad.size:
            i = int(bad[0])
            msg = f"{source}: NaN pose at estimate {i} (stamp {stamps[i]} ns) whose status is {status[i]}"
            raise DataError(msg)
        norms = np.linalg.norm(quats, axis=1)
        bad = np.flatnonzero(~lost & (np.abs(norms - 1.0) > QUAT_NORM_TOLERANCE))
        if bad.size:
            i = int(bad[0])
            msg = f"{source}: non-unit quaternion at estimate {i} (stamp {stamps[i]} ns, norm {norms[i]:.6g})"
            raise DataError(msg)
        quats = quats.copy()
        quats[~lost] /= norms[~lost, None]
        positions = positions.copy()
        positions[lost] = np.nan
        quats[lost] = np.nan
        cov_finite = np.isfinite(covariance).all(axis=(1, 2))
        if not cov_finite.all():
            cov_partial = ~cov_finite & ~np.isnan(covariance).all(axis=(1, 2))
            bad = np.flatnonzero(cov_partial)
            if bad.size:
                i = int(bad[0])
                msg = f"{source}: covariance of estimate {i} (stamp {stamps[i]} ns) is partly NaN or infinite"
                raise DataError(msg)
        if cov_finite.any():
            rows = np.flatnonzero(cov_finite)
            C = covariance[rows]
            asym = np.abs(C - np.swapaxes(C, 1, 2)).max(axis=(1, 2))
            bad = np.flatnonzero(asym > 1e-9 * np.maximum(np.abs(C).max(axis=(1, 2)), 1e-300))
            if bad.size:
                i = int(rows[bad[0]])
                msg = (
                    f"{source}: covariance of estimate {i} (stamp {stamps[i]} ns) is not symmetric"
                )
                raise DataError(msg)
        vel_finite = np.isfinite(velocity).all(axis=1)
        if not vel_finite.all():
            bad = np.flatnonzero(~vel_finite & ~np.isnan(velocity).all(axis=1))
            if bad.size:
                i = int(bad[0])
                msg = f"{source}: velocity of estimate {i} (stamp {stamps[i]} ns) is partly NaN or infinite"
                raise DataError(msg)
        arrays = (stamps, status, positions, quats, covariance, velocity)
        for a in arrays:
            a.setflags(write=False)
        return cls(*arrays)

    @classmethod
    def coerce(
        cls, estimates: EstimateTable | Trajectory | pd.DataFrame | Iterable[PoseEstimate]
    ) -> EstimateTable:
        """Any of the estimate representations vico uses as a table."""
        if isinstance(estimates, EstimateTable):
            return estimates
        if isinstance(estimates, Trajectory):
            return cls.from_trajectory(estimates)
        pandas = sys.modules.get("pandas")  # not imported: nothing can be a DataFrame
        if pandas is not None and isinstance(estimates, pandas.DataFrame):
            return cls.from_dataframe(estimates)
        return cls.from_estimates(cast("Iterable[PoseEstimate]", estimates))

    # -- views
    @property
    def lost(self) -> NDArray[np.bool_]:
        return np.asarray(self.status == Status.LOST.value)

    @property
    def has_covariance(self) -> NDArray[np.bool_]:
        """Rows whose covariance is present (finite)."""
        return np.asarray(np.isfinite(self.covariance).all(axis=(1, 2)))

    def usable_indices(
        self, statuses: Sequence[Status] = (Status.TRACKING, Status.PREDICTED)
    ) -> NDArray[np.intp]:
        """Row indices whose status is in ``statuses`` (``LOST`` is never usable: it has no pose)."""
        wanted = [Status(s).value for s in statuses if Status(s) is not Status.LOST]
        return np.flatnonzero(np.isin(self.status, wanted))

    def trajectory(
        self, statuses: Sequence[Status] = (Status.TRACKING, Status.PREDICTED)
    ) -> Trajectory:
        """The poses whose status is in ``statuses`` (``LOST`` ones carry none and are skipped)."""
        keep = self.usable_indices(statuses)
        return Trajectory(self.stamps_ns[keep], self.positions[keep], self.quats_xyzw[keep])

    # -- conversion
    def to_columns(self) -> dict[str, NDArray[Any]]:
        """The columns of :data:`ESTIMATE_COLUMNS` as NumPy arrays (copies)."""
        data: dict[str, NDArray[Any]] = {
            "stamp_ns": self.stamps_ns.copy(),
            "status": self.status.copy(),
        }
        pose = np.hstack([self.positions, self.quats_xyzw])
        for k, c in enumerate(POSE_COLUMNS):
            data[c] = pose[:, k].copy()
        upper = self.covariance[:, _UPPER[0], _UPPER[1]]
        for k, c in enumerate(COVARIANCE_COLUMNS):
            data[c] = upper[:, k].copy()
        for k, c in enumerate(VELOCITY_COLUMNS):
            data[c] = self.velocity[:, k].copy()
        return data

    def to_dataframe(self) -> pd.DataFrame:
        """The estimates DataFrame with the columns of :data:`ESTIMATE_COLUMNS`."""
        import pandas as pd

        data: dict[str, Any] = self.to_columns()
        data["status"] = pd.Series(self.status.astype(object), dtype=object)
        return pd.DataFrame(data, columns=list(ESTIMATE_COLUMNS))

    def to_estimates(self) -> list[PoseEstimate]:
        """One :class:`PoseEstimate` per row."""
        n = len(self)
        T = np.full((n, 4, 4), np.nan)
        usable = ~self.lost
        T[usable] = poses_from_pq(self.positions[usable], self.quats_xyzw[usable])
        has_cov: list[bool] = self.has_covariance.tolist()
        has_vel: list[bool] = np.asarray(np.isfinite(self.velocity).all(axis=1)).tolist()
        return [
            PoseEstimate(
                int(self.stamps_ns[i]),
                T[i],
                self.covariance[i].copy() if has_cov[i] else None,
                Status(str(self.status[i])),
                (self.velocity[i, :3].copy(), self.velocity[i, 3:].copy()) if has_vel[i] else None,
            )
            for i in range(n)
        ]


def estimates_to_dataframe(
    estimates: Iterable[PoseEstimate] | EstimateTable,
) -> pd.DataFrame:
    """The estimates DataFrame of a :class:`PoseEstimate` sequence (see the module docstring)."""
    return EstimateTable.coerce(estimates).to_dataframe()


def estimates_from_dataframe(frame: pd.DataFrame, source: str = "estimates") -> list[PoseEstimate]:
    """The :class:`PoseEstimate` list of an estimates DataFrame (inverse of :func:`estimates_to_dataframe`)."""
    return EstimateTable.from_dataframe(frame, source).to_estimates()


def write_estimates_parquet(
    path: str | Path,
    estimates: Iterable[PoseEstimate] | EstimateTable | pd.DataFrame,
    processing_s: ArrayLike | None = None,
) -> None:
    """Write ``estimates.parquet`` atomically (the file appears complete or not at all).

    The columns of :data:`ESTIMATE_COLUMNS`: ``stamp_ns`` int64, ``status`` string, the rest
    float64 with NaN stored as null; built from NumPy, without pandas. ``processing_s`` (one
    value per estimate: the seconds the localizer took for that frame, as a replay measures
    them) adds the column :data:`PROCESSING_COLUMN`, which readers of the table ignore.
    """
    from .tables import write_parquet

    table = EstimateTable.coerce(estimates)
    columns = table.to_columns()
    if processing_s is not None:
        seconds = np.asarray(processing_s, dtype=np.float64).reshape(-1)
        if seconds.shape[0] != len(table):
            msg = f"{path}: {seconds.shape[0]} processing times for {len(table)} estimates"
            raise DataError(msg)
        columns[PROCESSING_COLUMN] = seconds
    write_parquet(path, columns, metadata={b"vico": _PARQUET_SCHEMA_TAG})


def read_estimates_columns(path: str | Path) -> EstimateTable:
    """Read ``estimates.parquet`` into an :class:`EstimateTable` (validated, without pandas);
    problems name the file."""
    import pyarrow as pa

    from .tables import read_parquet

    path = Path(path)
    if not path.is_file():
        msg = f"{path}: no such file"
        raise LogError(msg)
    try:
        columns = read_parquet(path)
    except (pa.ArrowException, OSError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        msg = f"{path}: not a readable parquet file ({first})"
        raise LogError(msg) from None
    try:
        return EstimateTable.from_columns(columns, str(path))
    except DataError as exc:
        raise LogError(str(exc)) from None


def read_estimates_parquet(path: str | Path) -> pd.DataFrame:
    """Read ``estimates.parquet`` into the estimates DataFrame (validated); problems name the file."""
    return read_estimates_columns(path).to_dataframe()
