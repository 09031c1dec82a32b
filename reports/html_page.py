"""Shared machinery of vico's HTML pages: the Jinja2 environment, inlined assets, JSON that is safe
inside ``<script>``, number formatting and atomic page writes.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, TypeGuard

import numpy as np
from markupsafe import Markup

from vico.datasets.errors import ReportError
from vico.datasets.fileio import atomic_write_text

from .results import flatten_metrics

__all__ = [
    "figure_data",
    "flat_rows",
    "fmt",
    "fmt_percent",
    "get_path",
    "is_number",
    "plot_template",
    "plotly_js",
    "render_template",
    "script_json",
    "value_text",
    "write_page",
]

_JSON_ESCAPES = {
    ord("<"): "\\u003c",
    ord(">"): "\\u003e",
    ord("&"): "\\u0026",
    0x2028: "\\u2028",
    0x2029: "\\u2029",
}

# ----------------------------------------------------------------------------- JSON and pages


def script_json(data: Any) -> Markup:
    """``data`` as JSON safe to place inside a ``<script>`` element.

    ``<``, ``>`` and ``&`` (and the JavaScript line separators) become ``\\u`` escapes, which
    JSON and JavaScript read back as the same characters, so ``</script>`` and ``<!--`` cannot
    occur in the text. NaN and infinities are rejected (plot data carries them in binary arrays).
    """
    text = json.dumps(data, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    return Markup(text.translate(_JSON_ESCAPES))


def figure_data(figure: Any) -> dict[str, Any]:
    """A plotly figure as ``{"data", "layout"}`` (arrays as typed base64), template removed: the
    page applies one shared template to every figure."""
    import plotly.io as pio

    data: dict[str, Any] = json.loads(pio.to_json(figure, validate=False, remove_uids=True))
    data.get("layout", {}).pop("template", None)
    return {"data": data.get("data", []), "layout": data.get("layout", {})}


@cache
def plotly_js() -> str:
    import plotly.offline

    text = plotly.offline.get_plotlyjs()
    # an inline script ends at the first "</script" whatever the JavaScript means
    return text.replace("</script", "<\\/script")


@cache
def plot_template() -> dict[str, Any]:
    import plotly.io as pio

    template: dict[str, Any] = json.loads(
        pio.json.to_json_plotly(pio.templates["plotly_white"].to_plotly_json())
    )
    return template


@cache
def _environment() -> Any:
    import jinja2

    folder = resources.files("vico.reports")
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(folder)),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )
    env.filters["script_json"] = script_json
    env.globals["asset"] = _asset
    return env


@cache
def _asset(name: str) -> Markup:
    """The text of a packaged ``.css``/``.js`` file, to inline (ours, no ``</`` inside)."""
    text = resources.files("vico.reports").joinpath(name).read_text(encoding="utf-8")
    if "</" in text:
        msg = f"packaged asset {name} contains '</', which would end its inline element"
        raise ReportError(msg)
    return Markup(text)


def write_page(path: Path, text: str) -> Path:
    """Write a page atomically; an unwritable folder is a :class:`ReportError`."""
    try:
        atomic_write_text(path, text)
    except OSError as exc:
        msg = f"{path}: cannot write ({exc.strerror or type(exc).__name__})"
        raise ReportError(msg) from None
    return path


def render_template(name: str, **context: Any) -> str:
    return str(_environment().get_template(name).render(**context))


# ----------------------------------------------------------------------------- formatting


def is_number(value: Any) -> TypeGuard[float]:
    """A finite real number (not a bool)."""
    return (
        isinstance(value, int | float | np.integer | np.floating)
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )


def fmt(value: Any, unit: str = "", digits: int = 4) -> str:
    """A number with ``digits`` significant digits and its unit, ``-`` when absent."""
    if not is_number(value):
        return "-" if value is None or isinstance(value, float | np.floating) else str(value)
    v = float(value)
    text = f"{v:.{digits}g}"
    return f"{text} {unit}" if unit else text


def fmt_percent(value: Any) -> str:
    return f"{100.0 * float(value):.1f} %" if is_number(value) else "-"


def get_path(tree: Mapping[str, Any], dotted: str) -> Any:
    node: Any = tree
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def value_text(value: Any) -> str:
    """A config or metadata value as text: strings as they are, the rest as JSON."""
    if isinstance(value, str):
        return value
    try:
        return json.dumps(value, ensure_ascii=False, sort_keys=True)
    except (TypeError, ValueError):
        return str(value)


def flat_rows(data: Mapping[str, Any]) -> list[tuple[str, str]]:
    return [(k, value_text(v)) for k, v in flatten_metrics(data).items()]
