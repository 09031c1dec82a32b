"""Atomic output: write to a temporary file or folder beside the target, then rename."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

__all__ = [
    "atomic_directory",
    "atomic_open",
    "atomic_write_bytes",
    "atomic_write_text",
    "read_json_object",
    "read_text",
]


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[Any]]:
    """Open ``path`` for writing (mode ``"w"`` or ``"wb"``) so that it appears complete or not at all.

    The data goes to a hidden temporary file in the same folder, which is renamed over
    ``path`` when the block ends without an exception and removed otherwise.
    """
    if mode not in ("w", "wb"):
        msg = f"atomic_open supports modes 'w' and 'wb', not {mode!r}"
        raise ValueError(msg)
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, mode, encoding=None if "b" in mode else "utf-8") as handle:
            yield handle
            handle.flush()
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def read_text(path: str | os.PathLike[str], error: type[Exception] | None = None) -> str:
    """The UTF-8 text of ``path``; a missing or unreadable file raises ``error`` (default
    :class:`~vico.datasets.errors.LogError`) with one line naming the file."""
    from .errors import LogError

    exc_type = error or LogError
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        msg = f"{path}: no such file"
        raise exc_type(msg) from None
    except IsADirectoryError:
        msg = f"{path}: is a folder, not a file"
        raise exc_type(msg) from None
    except (OSError, UnicodeDecodeError) as exc:
        msg = f"{path}: cannot read ({exc})"
        raise exc_type(msg) from None


def read_json_object(
    path: str | os.PathLike[str], error: type[Exception] | None = None
) -> dict[str, Any]:
    """The JSON object in ``path``; a missing file, invalid JSON or another JSON value raises
    ``error`` (default :class:`~vico.datasets.errors.LogError`) naming the file."""
    import json

    from .errors import LogError

    exc_type = error or LogError
    text = read_text(path, exc_type)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        msg = f"{path}: not valid JSON ({exc})"
        raise exc_type(msg) from None
    if not isinstance(data, dict):
        msg = f"{path}: expected a JSON object, found {type(data).__name__}"
        raise exc_type(msg)
    return data


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_open(path, "w") as handle:
        handle.write(text)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as handle:
        handle.write(data)


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike[str], *, replace: bool = False) -> Iterator[Path]:
    """Build a folder under a temporary name and rename it to ``path`` at the end.

    Yields the temporary folder to fill. With ``replace`` an existing ``path`` is
    swapped out and removed only after the new folder is complete.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o755)
        if target.exists() and replace:
            old = target.with_name(f".{target.name}.old-{os.getpid()}")
            os.replace(target, old)
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
