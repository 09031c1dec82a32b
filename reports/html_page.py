"""Shared machinery of vico's HTML pages: the Jinja2 environment, inlined assets, JSON that is safe
inside ``<script>``, number formatting and atomic page writes.
"""

from __future__ import annotations

import base64
import contextlib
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
from vico.datasets.fileio import atomic_open, atomic_write_text

from .results import flatten_metrics

__all__ = [
    "PLOTLY_JS_SLOT",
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
    "with_plotly_js",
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


# plotly.js typed arrays: NumPy dtype -> its short name (plotly.py's ``plotlyjsShortTypes``)
_TYPED_ARRAYS = {
    "int8": "i1",
    "uint8": "u1",
    "int16": "i2",
    "uint16": "u2",
    "int32": "i4",
    "uint32": "u4",
    "float32": "f4",
    "float64": "f8",
}
# keys whose arrays plotly.py leaves as lists
_UNTYPED_KEYS = frozenset({"geojson", "layer", "layers", "range"})


def _typed_array(values: np.ndarray) -> Any:
    """A NumPy array as plotly.py serializes it: a typed array ``{"dtype", "bdata"[, "shape"]}``
    (base64 of its bytes; int64 narrowed to the smallest integer type that holds it), a list
    when it is empty or of another type."""
    v = values
    if v.size == 0:
        return []
    if v.dtype.kind in "iu" and v.dtype.itemsize == 8:
        lo, hi = int(v.min()), int(v.max())
        signed = v.dtype.kind == "i"
        for small in (np.int8, np.int16, np.int32) if signed else (np.uint8, np.uint16, np.uint32):
            info = np.iinfo(small)
            if info.min <= lo and hi <= info.max:
                v = v.astype(small)
                break
    name = _TYPED_ARRAYS.get(str(v.dtype))
    if name is None:
        return _plotly_json(v.tolist())
    v = np.ascontiguousarray(v, dtype=v.dtype.newbyteorder("<"))
    out: dict[str, Any] = {"dtype": name, "bdata": base64.b64encode(v.tobytes()).decode("ascii")}
    if v.ndim > 1:
        out["shape"] = str(v.shape)[1:-1]
    return out


def _plotly_json(value: Any, key: str = "") -> Any:
    """``value`` with NumPy arrays as typed arrays, NumPy scalars as Python numbers and NaN or
    infinite numbers as ``None``: what ``plotly.io.to_json`` makes of a figure."""
    if isinstance(value, np.ndarray):
        return _plotly_json(value.tolist()) if key in _UNTYPED_KEYS else _typed_array(value)
    if isinstance(value, Mapping):
        return {str(k): _plotly_json(v, str(k)) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plotly_json(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def figure_data(figure: Any) -> dict[str, Any]:
    """A figure as the JSON data of ``Plotly.newPlot``: ``{"data", "layout"}`` with arrays as
    typed base64 arrays, template removed (the page applies one shared template to every
    figure). ``figure`` is a plotly-JSON dict (what :mod:`vico.reports.figures` builds) or a
    plotly ``Figure`` (serialized by plotly.io, imported for it only)."""
    if isinstance(figure, Mapping):
        data = _plotly_json({"data": figure.get("data", []), "layout": figure.get("layout", {})})
    else:
        import plotly.io as pio

        data = json.loads(pio.to_json(figure, validate=False, remove_uids=True))
    layout = dict(data.get("layout", {}))
    layout.pop("template", None)
    return {"data": data.get("data", []), "layout": layout}


def _plotly_file(relative: str) -> bytes:
    """A file of the plotly package's data, read without importing plotly (whose import and
    ``plotly.io`` cost a tenth of a second and more)."""
    import importlib.util

    spec = importlib.util.find_spec("plotly")
    for folder in (spec.submodule_search_locations or []) if spec else []:
        path = Path(folder) / relative
        if path.is_file():
            return path.read_bytes()
    import pkgutil  # not a plain folder (a zip): the package's own loader

    raw = pkgutil.get_data("plotly", relative)
    if raw is None:
        msg = f"plotly's {relative} is missing"
        raise ReportError(msg)
    return raw


@cache
def _plotly_js_bytes() -> bytes:
    text = _plotly_file("package_data/plotly.min.js")
    # an inline script ends at the first "</script" whatever the JavaScript means
    return text.replace(b"</script", b"<\\/script")


@cache
def plotly_js() -> str:
    """plotly.min.js of the installed plotly (what ``plotly.offline.get_plotlyjs()`` returns),
    safe to inline in a ``<script>``."""
    return _plotly_js_bytes().decode("utf-8")


#: Where a page's template puts plotly.js: markup that no text from data can contain (its ``<``
#: are escaped), replaced after rendering (:func:`with_plotly_js`, :func:`write_page`) so that
#: the 4.8 MB of plotly.js are not copied through Jinja2 and are written as read.
PLOTLY_JS_SLOT = Markup("<vico-plotly-js/>")


def _split_slot(text: str) -> tuple[str, str] | None:
    head, slot, tail = text.rpartition(PLOTLY_JS_SLOT)
    return (head, tail) if slot else None


def with_plotly_js(text: str) -> str:
    """A rendered page with plotly.js in place of :data:`PLOTLY_JS_SLOT`."""
    parts = _split_slot(text)
    return text if parts is None else parts[0] + plotly_js() + parts[1]


@cache
def plot_template() -> dict[str, Any]:
    """plotly's ``plotly_white`` template (``plotly.io.templates["plotly_white"]``), read from
    its JSON file."""
    template: dict[str, Any] = json.loads(_plotly_file("package_data/templates/plotly_white.json"))
    return template


def _bytecode_cache(directory: str | None = None) -> Any:
    """Jinja2's cache of compiled templates (lexing, parsing and compiling the report's template
    costs a tenth of a second in every process): by default in Jinja2's own per-user folder in
    the temporary directory (mode 0700, checked), keyed by each template's source, so an edited
    template is compiled anew. It never fails a page: ``None`` without a usable folder, and an
    unreadable or unwritable entry is compiled as if absent."""
    import jinja2

    class _Cache(jinja2.FileSystemBytecodeCache):
        def load_bytecode(self, bucket: Any) -> None:
            try:
                super().load_bytecode(bucket)
            except Exception:  # a truncated or foreign file: compile instead
                bucket.reset()

        def dump_bytecode(self, bucket: Any) -> None:
            with contextlib.suppress(OSError):
                super().dump_bytecode(bucket)

    try:
        return _Cache(directory)
    except (OSError, RuntimeError):  # no safe folder: compile every time
        return None


def _make_environment(bytecode_cache: Any = None) -> Any:
    import jinja2

    folder = resources.files("vico.reports")
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(folder)),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        bytecode_cache=bytecode_cache,
    )
    env.filters["script_json"] = script_json
    env.globals["asset"] = _asset
    return env


@cache
def _environment() -> Any:
    return _make_environment(_bytecode_cache())


@cache
def _asset(name: str) -> Markup:
    """The text of a packaged ``.css``/``.js`` file, to inline (ours, no ``</`` inside)."""
    text = resources.files("vico.reports").joinpath(name).read_text(encoding="utf-8")
    if "</" in text:
        msg = f"packaged asset {name} contains '</', which would end its inline element"
        raise ReportError(msg)
    return Markup(text)


def write_page(path: Path, text: str) -> Path:
    """Write a page atomically, plotly.js in place of :data:`PLOTLY_JS_SLOT` (written from its
    bytes); an unwritable folder is a :class:`ReportError`."""
    parts = _split_slot(text)
    try:
        if parts is None:
            atomic_write_text(path, text)
        else:
            with atomic_open(path, "wb") as handle:
                handle.write(parts[0].encode("utf-8"))
                handle.write(_plotly_js_bytes())
                handle.write(parts[1].encode("utf-8"))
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
