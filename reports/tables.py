"""Parquet tables as NumPy columns, read and written with pyarrow alone (no pandas).

:func:`read_parquet` gives a :class:`Columns` (name -> 1-D array, in file order);
:func:`write_parquet` writes NumPy columns atomically, zstd-compressed, so that
``pd.read_parquet(path)`` equals ``pd.DataFrame(columns)`` with the categorical columns as
``pd.Categorical``.

Conversions follow pyarrow's ``to_pandas`` for the types vico writes: integers, floats and
booleans as their NumPy dtypes (a null float is NaN, an integer column with nulls becomes
float64 with NaN); strings as ``str`` arrays (``object`` with ``None`` where there are nulls,
as for a column of nulls only);
dictionary-encoded (categorical) columns decoded to their values, the categories kept in
:attr:`Columns.categories` in the file's order. When writing, NaN in a float column is stored as
null, as ``pyarrow.Table.from_pandas`` stores it.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vico.datasets.fileio import atomic_open

__all__ = ["Columns", "read_parquet", "write_parquet"]


@dataclass(frozen=True, eq=False)
class Columns(Mapping[str, NDArray[Any]]):
    """A table as NumPy columns: ``table[name]`` is a 1-D array of :attr:`n_rows` values.

    ``len(table)`` and iteration are over the column names (a mapping); the number of rows is
    :attr:`n_rows`. ``categories[name]`` holds the categories, in order, of a column stored
    dictionary-encoded (a pandas categorical).
    """

    data: dict[str, NDArray[Any]]
    n_rows: int
    categories: dict[str, tuple[Any, ...]] = field(default_factory=dict)

    def __getitem__(self, name: str) -> NDArray[Any]:
        return self.data[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.data)

    def __len__(self) -> int:
        return len(self.data)


# ----------------------------------------------------------------------------- reading

# pyarrow's own to_numpy() goes through its pandas conversion, which imports pandas (half a
# second); the types vico stores are converted here from their buffers instead.


def _valid(array: Any) -> NDArray[np.bool_] | None:
    """The validity mask of an array with nulls (``None`` when it has none)."""
    if array.null_count == 0:
        return None
    bits = np.frombuffer(array.buffers()[0], dtype=np.uint8)
    return np.unpackbits(bits, bitorder="little")[array.offset : array.offset + len(array)].astype(
        bool
    )


def _fixed_width(array: Any) -> NDArray[Any] | None:
    """A numeric or boolean array as NumPy (a null float is NaN, an integer array with nulls
    float64 with NaN, a boolean one object with ``None``); ``None`` for any other type."""
    import pyarrow as pa

    kind = array.type
    n = len(array)
    valid = _valid(array)
    if pa.types.is_boolean(kind):
        if n == 0:
            return np.zeros(0, dtype=bool)
        bits = np.frombuffer(array.buffers()[1], dtype=np.uint8)
        values: NDArray[Any] = np.unpackbits(bits, bitorder="little")[
            array.offset : array.offset + n
        ].astype(bool)
        if valid is not None:
            values = values.astype(object)
            values[~valid] = None
        return values
    if pa.types.is_floating(kind) and kind.bit_width in (32, 64):
        dtype = np.dtype(f"f{kind.bit_width // 8}")
    elif pa.types.is_signed_integer(kind):
        dtype = np.dtype(f"i{kind.bit_width // 8}")
    elif pa.types.is_unsigned_integer(kind):
        dtype = np.dtype(f"u{kind.bit_width // 8}")
    else:
        return None
    if n == 0:
        return np.zeros(0, dtype=dtype)
    values = np.frombuffer(
        array.buffers()[1], dtype=dtype, count=n, offset=array.offset * dtype.itemsize
    )
    if valid is not None:
        values = values.astype(np.float64 if dtype.kind != "f" else dtype)
        values[~valid] = np.nan
    return values


def _chunk_numpy(array: Any) -> NDArray[Any]:
    """One chunk without dictionary encoding as NumPy (strings as ``str``, ``object`` with
    ``None`` where there are nulls)."""
    import pyarrow as pa

    kind = array.type
    if pa.types.is_null(kind):
        return np.full(len(array), None, dtype=object)
    values = _fixed_width(array)
    if values is not None:
        return values
    if pa.types.is_string(kind) or pa.types.is_large_string(kind):
        items = array.to_pylist()
        if array.null_count:
            out = np.empty(len(items), dtype=object)
            out[:] = items
            return out
        return np.array(items, dtype=str) if items else np.zeros(0, dtype=str)
    return np.asarray(array.to_numpy(zero_copy_only=False))  # other types: pyarrow's conversion


def _concat(parts: list[NDArray[Any]], empty: NDArray[Any]) -> NDArray[Any]:
    if not parts:
        return empty
    if len(parts) == 1:
        return parts[0]
    if len({p.dtype for p in parts}) > 1 and any(p.dtype == object for p in parts):
        parts = [p.astype(object) for p in parts]
    return np.concatenate(parts)


def _column(chunked: Any) -> tuple[NDArray[Any], tuple[Any, ...] | None]:
    """One column of a table whose dictionaries are unified: its values and, when it is
    dictionary-encoded, its categories."""
    import pyarrow as pa

    kind = chunked.type
    if not pa.types.is_dictionary(kind):
        empty = _chunk_numpy(pa.nulls(0, kind))
        return _concat([_chunk_numpy(c) for c in chunked.chunks], empty), None
    dictionary = (
        chunked.chunks[0].dictionary if chunked.num_chunks else pa.nulls(0, kind.value_type)
    )
    categories = _chunk_numpy(dictionary)
    parts = []
    for chunk in chunked.chunks:
        codes = _fixed_width(chunk.indices)
        if codes is None:  # pragma: no cover - arrow indices are integers
            msg = f"dictionary indices of type {chunk.indices.type}"
            raise TypeError(msg)
        valid = _valid(chunk.indices)
        if valid is None:
            parts.append(categories[codes.astype(np.intp)])
        else:
            values = np.full(len(codes), None, dtype=object)
            values[valid] = categories[codes[valid].astype(np.intp)]
            parts.append(values)
    return _concat(parts, categories[:0]), tuple(categories.tolist())


def read_parquet(path: str | os.PathLike[str], columns: Sequence[str] | None = None) -> Columns:
    """The columns of a parquet file (``columns``: only those, in that order) as NumPy arrays.

    Raises what pyarrow raises for a missing or unreadable file (``OSError``,
    ``pyarrow.ArrowException``) and ``KeyError`` for a column the file does not have.
    """
    import pyarrow.parquet as pq

    with pq.ParquetFile(path) as handle:
        if columns is not None:
            names = handle.schema_arrow.names
            missing = [c for c in columns if c not in names]
            if missing:
                msg = f"{path}: no column {', '.join(missing)}"
                raise KeyError(msg)
        table = handle.read(columns=None if columns is None else list(columns))
    table = table.unify_dictionaries()
    data: dict[str, NDArray[Any]] = {}
    categories: dict[str, tuple[Any, ...]] = {}
    for name in table.column_names:
        values, cats = _column(table.column(name))
        data[name] = values
        if cats is not None:
            categories[name] = cats
    return Columns(data, table.num_rows, categories)


# ----------------------------------------------------------------------------- writing

# pyarrow.array() asks pandas whether its argument is a pandas object, which imports pandas;
# the arrays are built from their buffers instead.

_INT32_MAX = np.iinfo(np.int32).max


def _bitmap(mask: NDArray[np.bool_]) -> Any:
    import pyarrow as pa

    return pa.py_buffer(np.packbits(mask, bitorder="little"))


def _string_array(items: list[Any]) -> Any:
    """Strings (``None``: null) as an arrow ``string`` array (``large_string`` past 2 GiB)."""
    import pyarrow as pa

    valid = np.array([v is not None for v in items], dtype=bool)
    encoded = [b"" if v is None else str(v).encode("utf-8") for v in items]
    offsets = np.zeros(len(encoded) + 1, dtype=np.int64)
    np.cumsum([len(b) for b in encoded], out=offsets[1:])
    large = offsets[-1] > _INT32_MAX
    kind = pa.large_string() if large else pa.string()
    offsets_buffer = pa.py_buffer(offsets if large else offsets.astype(np.int32))
    nulls = len(items) - int(valid.sum())
    validity = _bitmap(valid) if nulls else None
    return pa.Array.from_buffers(
        kind, len(items), [validity, offsets_buffer, pa.py_buffer(b"".join(encoded))], nulls
    )


def _arrow_array(name: str, values: NDArray[Any]) -> Any:
    """A 1-D NumPy array as an arrow array, as ``pyarrow.Table.from_pandas`` stores its pandas
    column: NaN in a float column as null, strings as ``string``."""
    import pyarrow as pa

    n = len(values)
    kind = values.dtype.kind
    if kind == "b":
        return pa.Array.from_buffers(pa.bool_(), n, [None, _bitmap(values)])
    if kind in "iuf" and values.dtype.itemsize in (1, 2, 4, 8):
        if kind == "f" and values.dtype.itemsize < 4:
            values = values.astype(np.float32)
        data = np.ascontiguousarray(values, dtype=values.dtype.newbyteorder("="))
        arrow_type = pa.from_numpy_dtype(data.dtype)
        nulls = 0
        validity = None
        if kind == "f":
            valid = ~np.isnan(data)
            nulls = n - int(valid.sum())
            validity = _bitmap(valid) if nulls else None
        return pa.Array.from_buffers(arrow_type, n, [validity, pa.py_buffer(data)], nulls)
    if kind == "U":
        return _string_array(values.tolist())
    if kind == "O":
        items = values.tolist()
        if all(v is None for v in items):  # pandas keeps it object; arrow: the null type
            return pa.nulls(n)
        if all(v is None or isinstance(v, str) for v in items):
            return _string_array(items)
        converted = np.asarray(items)
        if converted.dtype.kind != "O":
            return _arrow_array(name, converted)
    msg = f"write_parquet: column {name!r} has dtype {values.dtype}, which vico does not store"
    raise TypeError(msg)


def _codes_dtype(n_categories: int) -> Any:
    """The codes dtype pandas gives a categorical with this many categories."""
    for dtype in (np.int8, np.int16, np.int32):
        if n_categories < np.iinfo(dtype).max:
            return dtype
    return np.int64


def _dictionary_array(name: str, values: NDArray[Any], categories: Sequence[Any] | None) -> Any:
    """``values`` dictionary-encoded over ``categories`` (default: the sorted distinct values,
    as ``pd.Categorical`` takes them); ``None`` values are nulls."""
    import pyarrow as pa

    if values.dtype == object:
        present_mask = np.array([v is not None for v in values.tolist()], dtype=bool)
        present = np.asarray(values[present_mask].tolist())
    else:
        present_mask = np.ones(len(values), dtype=bool)
        present = values
    if categories is None:
        cats = np.sort(present)  # pd.Categorical's categories: the sorted distinct values
        if cats.size:
            cats = cats[np.concatenate([[True], cats[1:] != cats[:-1]])]
    else:
        cats = np.asarray(list(categories))
        if len(set(cats.tolist())) != len(cats):
            msg = f"write_parquet: the categories of column {name!r} repeat a value"
            raise ValueError(msg)
    codes = np.zeros(len(values), dtype=_codes_dtype(len(cats)))
    if present.size:
        if cats.size == 0:
            msg = f"write_parquet: column {name!r} has values but no categories"
            raise ValueError(msg)
        order = np.argsort(cats, kind="stable")
        sorted_cats = cats[order]
        pos = np.clip(np.searchsorted(sorted_cats, present), 0, len(cats) - 1)
        unknown = sorted_cats[pos] != present
        if np.any(unknown):
            msg = f"write_parquet: column {name!r} holds {present[unknown][0].item()!r}, which is not one of its categories {cats.tolist()}"
            raise ValueError(msg)
        codes[present_mask] = order[pos]
    nulls = len(values) - int(present_mask.sum())
    indices = pa.Array.from_buffers(
        pa.from_numpy_dtype(codes.dtype),
        len(codes),
        [_bitmap(present_mask) if nulls else None, pa.py_buffer(codes)],
        nulls,
    )
    return pa.DictionaryArray.from_arrays(indices, _arrow_array(name, cats))


def write_parquet(
    path: str | os.PathLike[str],
    columns: Mapping[str, ArrayLike],
    *,
    categorical: Iterable[str] | Mapping[str, Sequence[Any]] = (),
    metadata: Mapping[bytes, bytes] | None = None,
) -> None:
    """Write ``columns`` (name -> 1-D array, all of one length) as a parquet table, atomically
    (the file appears complete or not at all), zstd-compressed, without importing pandas.

    ``pd.read_parquet(path)`` equals ``pd.DataFrame(columns)`` with each column named in
    ``categorical`` as a ``pd.Categorical``: over the sorted distinct values when
    ``categorical`` names it, over the given categories in their order (unused ones kept) when
    ``categorical`` maps it to them. A value outside its categories is an error (pandas would
    make it NaN). Columns may be booleans, integers, floats (NaN is stored as null, as
    ``pyarrow.Table.from_pandas`` stores it) or strings (``None``: null). ``metadata`` becomes
    the schema's key-value metadata.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    if isinstance(categorical, Mapping):
        explicit: dict[str, Sequence[Any] | None] = {str(k): v for k, v in categorical.items()}
    else:
        explicit = dict.fromkeys((str(c) for c in categorical), None)
    unknown = [c for c in explicit if c not in columns]
    if unknown:
        msg = f"write_parquet: categorical columns {unknown} are not among the columns"
        raise ValueError(msg)
    arrays = []
    length: int | None = None
    for name, column in columns.items():
        values = np.asarray(column)
        if values.ndim != 1:
            msg = f"write_parquet: column {name!r} has shape {values.shape}, not one dimension"
            raise ValueError(msg)
        if length is not None and len(values) != length:
            msg = f"write_parquet: column {name!r} has {len(values)} rows, the others {length}"
            raise ValueError(msg)
        length = len(values)
        if name in explicit:
            arrays.append(_dictionary_array(name, values, explicit[name]))
        else:
            arrays.append(_arrow_array(name, values))
    table = pa.Table.from_arrays(arrays, names=[str(n) for n in columns])
    if metadata:
        table = table.replace_schema_metadata(dict(metadata))
    with atomic_open(path, "wb") as handle:
        pq.write_table(table, handle, compression="zstd")
