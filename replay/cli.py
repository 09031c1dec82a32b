"""The ``vico`` command line: a thin layer that parses, calls the library, prints.

Each area registers its commands from its own module (``cli_*.py``, listed in
``_COMMAND_MODULES``); those modules import heavy libraries only inside the commands, so
``vico --help`` stays fast. Only this layer prints or exits: a :class:`VicoError` becomes one
line on stderr and exit status 2, any other exception (vico's own failure) one line and exit
status 1 (``--debug`` shows the traceback instead).
"""

from __future__ import annotations

import atexit
import contextlib
import importlib
import os
import sys
from collections.abc import Sequence
from typing import Any

import typer
from rich.console import Console
from typer.exceptions import TyperException

from vico.datasets.errors import VicoError

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_OK", "app", "err_console", "main", "out_console"]

EXIT_OK = 0
EXIT_FAILED = 1  # a run failed
EXIT_BAD_INPUT = 2  # bad input or usage

#: Modules that each define ``register(app)``; one line per area.
_COMMAND_MODULES = (
    "vico.replay.cli_logs",
    "vico.replay.cli_localizers",
    "vico.replay.cli_replay",
    "vico.replay.cli_evaluate",
    "vico.replay.cli_control",
    "vico.replay.cli_report",
    "vico.replay.cli_compare",
    "vico.replay.cli_synth",
)

_APP_SETTINGS: dict[str, Any] = {
    "name": "vico",
    "help": "Replay RGB-D camera logs through camera localizers, score them, drive the KUKA LWR IV controller.",
    "add_completion": True,  # --install-completion, --show-completion
    "no_args_is_help": True,
    "pretty_exceptions_enable": False,
    "rich_markup_mode": None,
    "context_settings": {"help_option_names": ["-h", "--help"]},
}
app = typer.Typer(**_APP_SETTINGS)

out_console = Console(highlight=False, soft_wrap=True)
err_console = Console(stderr=True, highlight=False, soft_wrap=True)


@app.callback()
def _root(
    debug: bool = typer.Option(
        False, "--debug", help="Show the traceback of an error instead of one line."
    ),
) -> None:
    """vico: camera localization and visual coordination for the KUKA LWR IV."""


for _name in _COMMAND_MODULES:
    importlib.import_module(_name).register(app)


def _error_line(message: str) -> None:
    text = " ".join(str(message).split())
    err_console.print(f"vico: error: {text}", markup=False)


def _app_for(args: Sequence[str]) -> typer.Typer:
    """``app`` with only the command ``args`` name, when it names one.

    Typer builds the click command of every registered command on each call (their signatures,
    types and help texts: 0.06 s for all of them); a command line runs one. ``vico --help``,
    ``vico`` alone and unknown commands get the full ``app`` (its help lists every command; its
    usage error lists the choices).
    """
    if not args or args[0].startswith("-"):
        return app
    chosen = [c for c in app.registered_commands if _command_name(c) == args[0]]
    if len(chosen) != 1:
        return app
    single = typer.Typer(**_APP_SETTINGS)
    single.registered_callback = app.registered_callback
    single.registered_commands = chosen
    return single


def _command_name(info: Any) -> str:
    if info.name:
        return str(info.name)
    return str(info.callback.__name__).lower().replace("_", "-")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``vico`` console script; returns the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    if debug:
        args = [a for a in args if a != "--debug"]
    try:
        result = _app_for(args)(args=args, prog_name="vico", standalone_mode=False)
    except VicoError as exc:
        if debug:
            raise
        _error_line(str(exc))
        return EXIT_BAD_INPUT
    except typer.Exit as exc:
        return int(exc.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        _error_line("interrupted")
        return 130
    except TyperException as exc:  # usage errors: unknown option, missing argument, bad value
        if debug:
            raise
        message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        ctx = getattr(exc, "ctx", None)
        hint = (
            f" (see 'vico {ctx.info_name} --help')"
            if ctx is not None and ctx.parent is not None
            else ""
        )
        _error_line(f"{message}{hint}")
        return int(getattr(exc, "exit_code", EXIT_BAD_INPUT))
    except Exception as exc:  # vico's own failure, not the input's: one line, exit 1
        if debug:
            raise
        text = " ".join(str(exc).split())
        _error_line(
            f"internal error: {type(exc).__name__}{': ' + text if text else ''}"
            " (a bug in vico; --debug shows the traceback)"
        )
        return EXIT_FAILED
    if isinstance(result, int):
        return result
    return EXIT_OK


def console() -> None:
    """The ``vico`` console script: :func:`main`, then the process exits with its status
    without the interpreter's teardown.

    When a command returns, its outputs are complete (every file was written atomically and
    closed). What is left is Python freeing every module and object one by one, which after a
    replay that loaded Open3D and Pinocchio takes about 0.13 s of the user's wait (measured
    from outside: process end against the last ``atexit`` handler). The ``atexit`` handlers
    still run (logging, multiprocessing's children, temporary folders) and the standard streams
    are flushed; then ``os._exit``. A traceback (``--debug``) takes the interpreter's normal
    exit."""
    code = main()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    console()
