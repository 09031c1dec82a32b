"""Independent stages of a replay computed side by side in forked child processes.

After the localizer's pass, a replay's stages are single-threaded Python: the controller on the
estimates and on the ground truth, ``poses.mcap``, the parquet files, the report. Two of them do
not depend on each other (the ground-truth controller run and the estimate-driven one; writing
``poses.mcap`` and writing the rest), so on a machine with a second core :func:`start` runs one
in a forked child while the parent does the other. A fork shares the parent's memory copy on
write: nothing is imported again and the inputs are not copied; only the result comes back,
pickled through a pipe.

The child computes exactly what the parent would (same function, same inputs), so results do
not depend on whether a stage ran forked. Where forking is unavailable or would not help (one
core, no ``fork`` start method, a daemonic process such as a ``multiprocessing.Pool`` worker,
or :data:`ENABLED` turned off, as ``vico benchmark``'s workers do when they already fill the
cores), :func:`start` computes the value at once in the caller.
"""

from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Callable
from typing import Any, Generic, TypeVar

from vico.datasets.forking import opencv_idle
from vico.datasets.shm_events import available_cores

__all__ = ["ENABLED", "Pending", "available", "start"]

T = TypeVar("T")

#: Whether :func:`start` may fork (``vico benchmark`` workers that fill the cores turn it off).
ENABLED = True


def available() -> bool:
    """Whether :func:`start` runs its function in a child: enabled, a second core, ``fork``
    available and this process allowed children."""
    if not ENABLED or available_cores() < 2 or sys.platform == "win32":
        return False
    if "fork" not in multiprocessing.get_all_start_methods():
        return False
    return not multiprocessing.current_process().daemon


def _child(send: Any, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
    try:
        value = fn(*args)
    except BaseException as exc:  # every failure goes back to the parent, as it would be raised
        try:
            send.send((False, exc))
        except Exception:  # an exception that does not pickle: its type and text
            send.send((False, RuntimeError(f"{type(exc).__name__}: {exc}")))
    else:
        send.send((True, value))
    finally:
        send.close()


class Pending(Generic[T]):
    """A value being computed in a forked child (or computed already, without one)."""

    def __init__(self, fn: Callable[..., T], args: tuple[Any, ...], fork: bool) -> None:
        self._process: Any = None
        self._receive: Any = None
        self._done: tuple[bool, Any] | None = None  # (ok, value or exception)
        if not fork:
            try:
                self._done = (True, fn(*args))
            except Exception as exc:
                self._done = (False, exc)
            return
        context = multiprocessing.get_context("fork")
        self._receive, send = context.Pipe(duplex=False)
        self._process = context.Process(
            target=_child, args=(send, fn, args), name="vico-stage", daemon=True
        )
        with opencv_idle():  # the child must not inherit OpenCV's workers' locks
            self._process.start()
        send.close()

    @property
    def forked(self) -> bool:
        """Whether the value is computed in a child process."""
        return self._process is not None

    def result(self) -> T:
        """The function's value, or its exception raised here. Waits for the child."""
        if self._done is None:
            try:
                self._done = self._receive.recv()
            except EOFError:
                self._process.join()
                code = self._process.exitcode
                self._done = (False, RuntimeError(f"a forked replay stage died (exit {code})"))
            except Exception as exc:  # a value or an exception that does not unpickle
                self._done = (False, RuntimeError(f"a forked replay stage's result: {exc}"))
            finally:
                self._receive.close()
                self._process.join()
        ok, value = self._done
        if ok:
            return value  # type: ignore[return-value]
        raise value

    def cancel(self) -> None:
        """Stop the child if it is still running (the result is then never asked for)."""
        if self._process is not None and self._done is None:
            self._process.terminate()
            self._process.join()
            self._receive.close()
            self._done = (False, RuntimeError("cancelled"))


def start(fn: Callable[..., T], *args: Any) -> Pending[T]:
    """``fn(*args)`` in a forked child when :func:`available`, else computed now."""
    return Pending(fn, args, available())
