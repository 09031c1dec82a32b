"""Importing Open3D without its plotly/Dash viewer: the same module, a second and a half sooner.

``import open3d`` runs ``open3d.visualization``, which imports ``draw_plotly``, which imports
``plotly.graph_objects`` and Dash (with Flask, Werkzeug, asyncio and pydantic behind it): about
0.6 s of a 1.0-1.5 s import on a 2-core machine, for a viewer vico never calls. vico's
localizers need Open3D's registration and odometry only, and every replay of a depth localizer
pays the import once, in the fixed cost of the command.

:func:`install` puts a finder on ``sys.meta_path`` that answers for that one module,
``open3d.visualization.draw_plotly``, with a stand-in whose functions (``get_plotly_fig``,
``draw_plotly``, ``draw_plotly_server``, and any other public attribute, through the module's
``__getattr__``) load the real module from its file on first use and hand over to it. So
Open3D's viewer still works for a user who calls it in the same process; it just loads when
called. The finder steps aside (plain import) when the real module's file is not where Open3D
keeps it, or once Open3D has been imported.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import importlib.machinery

__all__ = ["DEFERRED", "install", "real_module"]

#: The Open3D submodule loaded on first use instead of at ``import open3d``.
DEFERRED = "open3d.visualization.draw_plotly"
#: Its functions that ``open3d.visualization`` imports by name.
_NAMES = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")


def real_module() -> types.ModuleType:
    """The real ``draw_plotly`` module, loaded from Open3D's file on first call (then kept)."""
    stub = sys.modules.get(DEFERRED)
    real = getattr(stub, "__vico_real__", None)
    if real is not None:
        return real
    origin = getattr(stub, "__file__", None)
    spec = importlib.util.spec_from_file_location(DEFERRED, origin) if origin else None
    if spec is None or spec.loader is None:
        msg = f"cannot load {DEFERRED} from {origin!r}"
        raise ImportError(msg)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if stub is not None:
        stub.__vico_real__ = module  # type: ignore[attr-defined]
    return module


def _deferred(name: str) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        return getattr(real_module(), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = f"Open3D's ``{name}``, loaded on first call (see vico.datasets.open3d_import)."
    return call


class _StubLoader:
    """Makes the stand-in module (a loader needs only these two methods)."""

    def __init__(self, origin: str) -> None:
        self.origin = origin

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType | None:
        return None  # the default module object

    def exec_module(self, module: types.ModuleType) -> None:
        module.__file__ = self.origin
        for name in _NAMES:
            setattr(module, name, _deferred(name))

        def __getattr__(name: str) -> Any:  # noqa: N807 - the module protocol's name
            if name.startswith("__"):  # the import system asks for __path__ and the like
                raise AttributeError(name)
            return getattr(real_module(), name)

        module.__getattr__ = __getattr__  # type: ignore[method-assign]


class _Finder:
    """Answers for :data:`DEFERRED` only (a meta-path finder needs only ``find_spec``)."""

    def find_spec(
        self,
        fullname: str,
        path: Sequence[str] | None,
        target: types.ModuleType | None = None,
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname != DEFERRED or not path:
            return None
        origin = Path(next(iter(path))) / "draw_plotly.py"
        if not origin.is_file():
            return None  # not the layout this was written for: the plain import
        # a loader needs create_module and exec_module only (importlib.abc costs 20 ms to import)
        loader: Any = _StubLoader(str(origin))
        return importlib.util.spec_from_loader(fullname, loader)


_FINDER = _Finder()


def install() -> None:
    """Defer Open3D's plotly viewer in this process (idempotent; nothing once Open3D is in)."""
    if "open3d" in sys.modules or any(f is _FINDER for f in sys.meta_path):
        return
    sys.meta_path.insert(0, _FINDER)
