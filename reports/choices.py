"""Parsing the closed sets of the evaluation (enums) with one-line errors that list the valid values."""

from __future__ import annotations

import enum
from typing import TypeVar

from vico.datasets.errors import EvaluationError

__all__ = ["choice"]

E = TypeVar("E", bound=enum.Enum)


def choice(cls: type[E], value: object, what: str) -> E:
    """``cls(value)``, or an :class:`EvaluationError` naming ``what`` and the valid values."""
    if isinstance(value, cls):
        return value
    try:
        return cls(value)
    except ValueError:
        valid = ", ".join(str(m.value) for m in cls)
        msg = f"unknown {what} {value!r} (valid: {valid})"
        raise EvaluationError(msg) from None
