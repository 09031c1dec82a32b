"""Estimates: PoseEstimate <-> DataFrame <-> estimates.parquet round trips, atomic writes, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from vico.datasets.errors import DataError, LogError
from vico.datasets.types import PoseEstimate, Status
from vico.reports import (
    EstimateTable,
    estimates_from_dataframe,
    estimates_to_dataframe,
    read_estimates_parquet,
    write_estimates_parquet,
)
from vico.reports.estimates import (
    _PARQUET_SCHEMA_TAG,
    COVARIANCE_COLUMNS,
    ESTIMATE_COLUMNS,
    read_estimates_columns,
)


def _estimates(n: int = 12, seed: int = 0) -> list[PoseEstimate]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        stamp = 1_700_000_000_000_000_000 + k * 33_333_333
        if k % 5 == 3:
            out.append(PoseEstimate.lost(stamp))
            continue
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=k).as_matrix()
        T[:3, 3] = rng.normal(size=3)
        cov = None
        if k % 2 == 0:
            A = rng.normal(size=(6, 6))
            cov = A @ A.T + np.eye(6)
        velocity = (rng.normal(size=3), rng.normal(size=3)) if k % 3 == 0 else None
        status = Status.PREDICTED if k % 4 == 1 else Status.TRACKING
        out.append(PoseEstimate(stamp, T, cov, status, velocity))
    return out


def _assert_same(a: list[PoseEstimate], b: list[PoseEstimate]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.stamp_ns == y.stamp_ns and x.status is y.status
        if x.status is Status.LOST:
            assert np.isnan(y.T_world_cam).all()
        else:
            np.testing.assert_allclose(y.T_world_cam, x.T_world_cam, rtol=0, atol=1e-14)
        if x.covariance is None:
            assert y.covariance is None
        else:
            assert y.covariance is not None
            np.testing.assert_array_equal(y.covariance, x.covariance)
        if x.velocity is None:
            assert y.velocity is None
        else:
            assert y.velocity is not None
            np.testing.assert_array_equal(y.velocity[0], x.velocity[0])
            np.testing.assert_array_equal(y.velocity[1], x.velocity[1])


def test_dataframe_columns_and_round_trip() -> None:
    estimates = _estimates()
    frame = estimates_to_dataframe(estimates)
    assert list(frame.columns) == list(ESTIMATE_COLUMNS)
    assert len(COVARIANCE_COLUMNS) == 21 and COVARIANCE_COLUMNS[:3] == (
        "cov_00",
        "cov_01",
        "cov_02",
    )
    assert frame["stamp_ns"].dtype == np.int64
    assert frame["status"].tolist()[:5] == ["TRACKING", "PREDICTED", "TRACKING", "LOST", "TRACKING"]
    lost = frame["status"] == "LOST"
    assert frame.loc[lost, ["x", "qw"]].isna().all().all()
    assert frame.loc[1, COVARIANCE_COLUMNS].isna().all()  # no covariance: NaN
    assert frame.loc[0, "cov_05"] == estimates[0].covariance[0, 5]  # type: ignore[index]
    _assert_same(estimates, estimates_from_dataframe(frame))


def test_parquet_round_trip_is_exact(tmp_path: Path) -> None:
    estimates = _estimates(40, seed=3)
    path = tmp_path / "estimates.parquet"
    write_estimates_parquet(path, estimates)
    frame = read_estimates_parquet(path)
    pd.testing.assert_frame_equal(frame, estimates_to_dataframe(estimates))
    _assert_same(estimates, estimates_from_dataframe(frame))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["estimates.parquet"]


def _write_through_pandas(path: Path, table: EstimateTable) -> None:
    """How write_estimates_parquet wrote the file before it stopped using pandas."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrow = pa.Table.from_pandas(table.to_dataframe(), preserve_index=False)
    arrow = arrow.replace_schema_metadata({b"vico": _PARQUET_SCHEMA_TAG})
    with path.open("wb") as handle:
        pq.write_table(arrow, handle, compression="zstd")


def test_parquet_is_the_file_the_pandas_writer_made(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    table = EstimateTable.from_estimates(_estimates(40, seed=5))
    new, old = tmp_path / "new.parquet", tmp_path / "old.parquet"
    write_estimates_parquet(new, table)
    _write_through_pandas(old, table)
    assert pq.read_table(new).equals(pq.read_table(old), check_metadata=True)
    assert pq.read_table(new).schema.field("status").type == "string"
    assert new.read_bytes() == old.read_bytes()
    frame = pd.read_parquet(new)
    pd.testing.assert_frame_equal(frame, pd.read_parquet(old))
    assert frame.loc[table.lost, "x"].isna().all() and frame["status"].tolist()[3] == "LOST"


def test_columns_and_dataframe_readers_agree(tmp_path: Path) -> None:
    estimates = _estimates(40, seed=3)
    path = tmp_path / "estimates.parquet"
    write_estimates_parquet(path, estimates)
    table = read_estimates_columns(path)
    reference = EstimateTable.from_dataframe(pd.read_parquet(path))
    for name in ("stamps_ns", "status", "positions", "quats_xyzw", "covariance", "velocity"):
        np.testing.assert_array_equal(getattr(table, name), getattr(reference, name), name)
    assert table.status.dtype == reference.status.dtype
    _assert_same(estimates, table.to_estimates())


def test_a_failed_write_leaves_the_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import pyarrow.parquet as pq

    path = tmp_path / "estimates.parquet"
    write_estimates_parquet(path, _estimates(5))
    before = path.read_bytes()

    def broken(*args: object, **kwargs: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(pq, "write_table", broken)
    with pytest.raises(OSError, match="disk full"):
        write_estimates_parquet(path, _estimates(8))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["estimates.parquet"]


def test_trajectory_skips_lost_estimates() -> None:
    table = EstimateTable.from_estimates(_estimates())
    traj = table.trajectory()
    assert len(traj) == len(table) - int(table.lost.sum())
    assert len(table.trajectory([Status.TRACKING])) < len(traj)


def _frame() -> pd.DataFrame:
    return estimates_to_dataframe(_estimates(6))


@pytest.mark.parametrize(
    ("change", "pattern"),
    [
        (lambda f: f.drop(columns=["qw"]), r"lacks columns \['qw'\]"),
        (
            lambda f: f.assign(status=["TRACKING", "FOUND", *f["status"][2:]]),
            "row 1 has status 'FOUND'",
        ),
        (lambda f: f.assign(x=[np.nan, *f["x"][1:]]), "NaN pose at estimate 0"),
        (lambda f: f.assign(qw=[3.0, *f["qw"][1:]]), "non-unit quaternion at estimate 0"),
        (lambda f: f.assign(stamp_ns=f["stamp_ns"][::-1].to_numpy()), "not strictly increasing"),
        (
            lambda f: f.assign(cov_00=[np.nan, *f["cov_00"][1:]]),
            "covariance of estimate 0 .* partly NaN",
        ),
        (lambda f: f.assign(vx=[np.nan, *f["vx"][1:]]), "velocity of estimate 0 .* partly NaN"),
    ],
)
def test_bad_tables_are_rejected(change, pattern: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(DataError, match=pattern):
        EstimateTable.from_dataframe(change(_frame()))
    frame = change(_frame())
    with pytest.raises(DataError, match=pattern):
        EstimateTable.from_columns({c: frame[c].to_numpy() for c in frame.columns})


def test_bad_columns_are_rejected() -> None:
    columns = {c: v.to_numpy() for c, v in _frame().items()}
    with pytest.raises(DataError, match="stamp_ns must hold integer nanoseconds"):
        EstimateTable.from_columns({**columns, "stamp_ns": columns["stamp_ns"].astype(str)})
    with pytest.raises(DataError, match="column qx must hold numbers"):
        EstimateTable.from_columns({**columns, "qx": np.array(["a"] * 6)})
    with pytest.raises(DataError, match="differ in length"):
        EstimateTable.from_columns({**columns, "vx": np.zeros(2)})


def test_bad_estimates_are_rejected() -> None:
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(DataError, match="not a rotation"):
        EstimateTable.from_estimates([PoseEstimate(0, T)])
    with pytest.raises(DataError, match="NaN pose at estimate 0 .* TRACKING"):
        EstimateTable.from_estimates([PoseEstimate(0, np.full((4, 4), np.nan))])


def test_unreadable_files_name_the_path(tmp_path: Path) -> None:
    missing = tmp_path / "none.parquet"
    with pytest.raises(LogError, match=f"{missing}: no such file"):
        read_estimates_parquet(missing)
    junk = tmp_path / "junk.parquet"
    junk.write_text("not parquet")
    with pytest.raises(LogError, match=f"{junk}: not a readable parquet file"):
        read_estimates_parquet(junk)
    bad = tmp_path / "bad.parquet"
    _frame().drop(columns=["status"]).to_parquet(bad)
    with pytest.raises(LogError, match=f"{bad}: the estimates table lacks columns"):
        read_estimates_parquet(bad)
    for read in (read_estimates_parquet, read_estimates_columns):
        with pytest.raises(LogError, match=f"{junk}: not a readable parquet file"):
            read(junk)
    strings = tmp_path / "strings.parquet"
    _frame().astype({"stamp_ns": str}).to_parquet(strings)
    with pytest.raises(LogError, match="stamp_ns must hold integer nanoseconds"):
        read_estimates_columns(strings)
    found = tmp_path / "found.parquet"
    _frame().assign(status=["TRACKING", "FOUND", *["TRACKING"] * 4]).to_parquet(found)
    with pytest.raises(LogError, match=f"{found}: row 1 has status 'FOUND'"):
        read_estimates_columns(found)


def test_processing_times_are_an_extra_column_the_readers_ignore(tmp_path: Path) -> None:
    from vico.reports.estimates import PROCESSING_COLUMN, read_estimates_columns
    from vico.reports.tables import read_parquet

    estimates = [PoseEstimate(k * 10, np.eye(4)) for k in range(3)]
    path = tmp_path / "e.parquet"
    write_estimates_parquet(path, estimates, [0.01, 0.02, 0.03])
    np.testing.assert_array_equal(read_parquet(path)[PROCESSING_COLUMN], [0.01, 0.02, 0.03])
    assert len(read_estimates_columns(path)) == 3
    with pytest.raises(DataError, match="2 processing times for 3 estimates"):
        write_estimates_parquet(tmp_path / "f.parquet", estimates, [0.01, 0.02])
    assert not (tmp_path / "f.parquet").exists()
