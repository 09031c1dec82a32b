"""vico.reports.tables: parquet written from NumPy columns and read back without pandas."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from vico.reports.tables import Columns, read_parquet, write_parquet

STATES = ["feasible", "projected", "holding"]


def _columns(n: int = 50, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    floats = rng.normal(size=n)
    floats[[3, 7]] = np.nan
    names = np.array([f"name-{k % 7}" for k in range(n)])
    maybe = np.array([None if k % 5 == 0 else f"é{k}" for k in range(n)], dtype=object)
    return {
        "stamp_ns": 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 5_000_000,
        "t": np.arange(n) * 0.005,
        "value": floats,
        "small": rng.normal(size=n).astype(np.float32),
        "count": rng.integers(0, 100, n).astype(np.int32),
        "flag": rng.random(n) < 0.3,
        "name": names,
        "maybe": maybe,
        "state": np.array([STATES[k % 2] for k in range(n)]),  # "holding" never occurs
        "kind": np.array(["b", "c", "a"] * (n // 3) + ["b"] * (n % 3)),
    }


def _expected(columns: dict[str, np.ndarray], categories: dict) -> pd.DataFrame:
    """What the brief promises: ``pd.DataFrame(columns)`` with the categorical columns."""
    frame = pd.DataFrame(columns)
    for name, cats in categories.items():
        frame[name] = pd.Categorical(columns[name], categories=cats)
    return frame


def test_pandas_reads_what_pandas_would_have_made(tmp_path: Path) -> None:
    columns = _columns()
    path = tmp_path / "table.parquet"
    write_parquet(path, columns, categorical={"state": STATES, "kind": ["a", "b", "c"]})
    frame = pd.read_parquet(path)
    pd.testing.assert_frame_equal(
        frame, _expected(columns, {"state": STATES, "kind": ["a", "b", "c"]})
    )
    assert frame["state"].cat.categories.tolist() == STATES  # unused categories kept, in order
    assert frame["value"].isna().sum() == 2


def test_named_categorical_columns_take_the_sorted_values(tmp_path: Path) -> None:
    columns = _columns()
    path = tmp_path / "table.parquet"
    write_parquet(path, columns, categorical=["kind", "state"])
    frame = pd.read_parquet(path)
    expected = pd.DataFrame(columns)
    expected["kind"] = pd.Categorical(columns["kind"])  # pandas' default: sorted distinct values
    expected["state"] = pd.Categorical(columns["state"])
    pd.testing.assert_frame_equal(frame, expected)
    assert frame["kind"].cat.categories.tolist() == ["a", "b", "c"]


def test_the_file_is_zstd_compressed_and_nan_is_null(tmp_path: Path) -> None:
    path = tmp_path / "table.parquet"
    write_parquet(path, _columns(), categorical={"state": STATES}, metadata={b"vico": b"tag"})
    meta = pq.ParquetFile(path).metadata
    row_group = meta.row_group(0)
    assert {row_group.column(i).compression for i in range(row_group.num_columns)} == {"ZSTD"}
    table = pq.read_table(path)
    assert table.schema.metadata == {b"vico": b"tag"}
    assert table.column("value").null_count == 2  # as pyarrow.Table.from_pandas stores NaN
    assert table.schema.field("state").type == pa.dictionary(pa.int8(), pa.string())
    assert table.schema.field("maybe").type == pa.string()
    assert table.column("maybe").null_count == 10


def test_same_table_as_from_pandas(tmp_path: Path) -> None:
    """What replay's ``pa.Table.from_pandas`` path stored, apart from the pandas metadata and
    pandas 3's ``large_string``: the same values, nulls and dictionaries."""
    columns = _columns()
    frame = _expected(columns, {"state": STATES})
    old = pa.Table.from_pandas(frame, preserve_index=False).replace_schema_metadata(None)
    path = tmp_path / "table.parquet"
    write_parquet(path, columns, categorical={"state": STATES})
    new = pq.read_table(path).replace_schema_metadata(None)
    assert new.column_names == old.column_names
    for name in new.column_names:
        a, b = new.column(name), old.column(name)
        if pa.types.is_large_string(b.type):
            b = b.cast(pa.string())
        if pa.types.is_dictionary(b.type) and pa.types.is_large_string(b.type.value_type):
            b = b.cast(pa.dictionary(b.type.index_type, pa.string()))
        assert a.type == b.type, name
        assert a.combine_chunks().equals(b.combine_chunks()), name


def test_read_parquet_gives_the_written_arrays(tmp_path: Path) -> None:
    columns = _columns()
    path = tmp_path / "table.parquet"
    write_parquet(path, columns, categorical={"state": STATES})
    table = read_parquet(path)
    assert isinstance(table, Columns)
    assert list(table) == list(columns) and table.n_rows == 50 and len(table) == len(columns)
    assert table.categories == {"state": tuple(STATES)}
    for name, values in columns.items():
        got = table[name]
        if values.dtype == object:
            assert got.dtype == object and got.tolist() == values.tolist(), name
        else:
            assert got.dtype == values.dtype, name
            np.testing.assert_array_equal(got, values, err_msg=name)
    only = read_parquet(path, ["t", "state"])
    assert list(only) == ["t", "state"] and only.categories == {"state": tuple(STATES)}
    with pytest.raises(KeyError, match="no column nope"):
        read_parquet(path, ["t", "nope"])


def test_read_parquet_agrees_with_pandas_on_many_row_groups(tmp_path: Path) -> None:
    """Files from other writers: several row groups (chunks), nulls in every kind of column,
    an integer column with nulls, a categorical whose chunks hold different values."""
    n = 40
    rng = np.random.default_rng(3)
    frame = pd.DataFrame(
        {
            "f": np.where(rng.random(n) < 0.2, np.nan, rng.normal(size=n)),
            "i": pd.array([None if k % 6 == 0 else k for k in range(n)], dtype="Int64"),
            "b": [None if k % 9 == 0 else bool(k % 2) for k in range(n)],
            "s": [None if k % 4 == 0 else f"s{k}" for k in range(n)],
            "c": pd.Categorical(
                [None if k % 11 == 0 else ("late" if k > 30 else "early") for k in range(n)],
                categories=["late", "early", "never"],
            ),
            "u8": np.arange(n, dtype=np.uint8),
        }
    )
    path = tmp_path / "chunks.parquet"
    pq.write_table(pa.Table.from_pandas(frame, preserve_index=False), path, row_group_size=7)
    assert pq.ParquetFile(path).metadata.num_row_groups == 6
    ours = read_parquet(path)
    theirs = pd.read_parquet(path)
    assert ours.categories == {"c": ("late", "early", "never")}
    assert theirs["c"].cat.categories.tolist() == ["late", "early", "never"]
    np.testing.assert_array_equal(ours["f"], theirs["f"].to_numpy())
    np.testing.assert_array_equal(ours["i"], theirs["i"].to_numpy(dtype=float, na_value=np.nan))
    np.testing.assert_array_equal(ours["u8"], theirs["u8"].to_numpy())
    for name in ("b", "s", "c"):
        expected = [None if pd.isna(v) else v for v in theirs[name].tolist()]
        assert ours[name].tolist() == expected, name


def test_empty_tables_round_trip(tmp_path: Path) -> None:
    columns = {k: v[:0] for k, v in _columns().items() if k != "state"}
    columns["nothing"] = np.array([], dtype=object)
    path = tmp_path / "empty.parquet"
    write_parquet(path, columns, categorical=["kind"])
    pd.testing.assert_frame_equal(
        pd.read_parquet(path), _expected(columns, {"kind": []}), check_index_type=False
    )
    table = read_parquet(path)
    assert table.n_rows == 0 and list(table) == list(columns)
    assert all(len(v) == 0 for v in table.values())
    assert table["name"].dtype.kind == "U" and table["t"].dtype == np.float64


def test_a_column_of_nulls_stays_object(tmp_path: Path) -> None:
    columns = {"a": np.arange(3), "none": np.array([None, None, None], dtype=object)}
    path = tmp_path / "nulls.parquet"
    write_parquet(path, columns)
    pd.testing.assert_frame_equal(pd.read_parquet(path), pd.DataFrame(columns))
    assert read_parquet(path)["none"].tolist() == [None, None, None]


@pytest.mark.parametrize(
    ("columns", "categorical", "error", "pattern"),
    [
        ({"a": np.zeros((3, 2))}, (), ValueError, "not one dimension"),
        ({"a": np.zeros(3), "b": np.zeros(4)}, (), ValueError, "has 4 rows, the others 3"),
        ({"a": np.array(["x", "y"])}, {"a": ["x"]}, ValueError, "'y', which is not one of"),
        ({"a": np.array(["x"])}, {"a": ["x", "x"]}, ValueError, "repeat a value"),
        ({"a": np.zeros(2)}, ["b"], ValueError, r"\['b'\] are not among the columns"),
        ({"a": np.array([1 + 2j])}, (), TypeError, "complex128, which vico does not store"),
    ],
)
def test_bad_columns_are_errors_and_write_nothing(
    tmp_path: Path, columns: dict, categorical: object, error: type, pattern: str
) -> None:
    path = tmp_path / "table.parquet"
    with pytest.raises(error, match=pattern):
        write_parquet(path, columns, categorical=categorical)  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []


def test_a_failed_write_leaves_the_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "table.parquet"
    write_parquet(path, {"a": np.arange(3.0)})
    before = path.read_bytes()

    def broken(*args: object, **kwargs: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(pq, "write_table", broken)
    with pytest.raises(OSError, match="disk full"):
        write_parquet(path, {"a": np.arange(5.0)})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["table.parquet"]


def test_writing_and_reading_import_no_pandas(tmp_path: Path) -> None:
    script = textwrap.dedent(
        f"""
        import sys
        import numpy as np
        from vico.reports.tables import read_parquet, write_parquet
        path = {str(tmp_path / "t.parquet")!r}
        write_parquet(path, {{"a": np.array([1.0, np.nan]), "s": np.array(["x", "y"]),
                              "b": np.array([True, False]), "c": np.array(["p", "q"])}},
                      categorical={{"c": ["q", "p"]}})
        table = read_parquet(path)
        assert table.categories == {{"c": ("q", "p")}}, table.categories
        assert table["s"].tolist() == ["x", "y"] and np.isnan(table["a"][1])
        print(sorted(m for m in ("pandas", "pyarrow.compute", "pyarrow.dataset") if m in sys.modules))
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "[]"
