"""The ``vico`` entry point builds only the command a command line names; the console script
exits with the command's status and all its output."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from vico.replay import cli

NAMES = [
    "inspect",
    "localizers",
    "replay",
    "benchmark",
    "demo",
    "evaluate",
    "control",
    "report",
    "compare",
    "generate",
    "scenarios",
]


@pytest.mark.parametrize("name", NAMES)
def test_a_command_line_gets_its_command_alone(name: str) -> None:
    single = cli._app_for([name, "whatever"])
    assert [cli._command_name(c) for c in single.registered_commands] == [name]
    assert single.registered_callback is cli.app.registered_callback


def test_every_registered_command_is_listed() -> None:
    assert sorted(cli._command_name(c) for c in cli.app.registered_commands) == sorted(NAMES)


@pytest.mark.parametrize("args", [[], ["--help"], ["nosuch"], ["-h", "replay"]])
def test_help_and_unknown_commands_get_the_whole_app(args: list[str]) -> None:
    assert cli._app_for(args) is cli.app


def test_top_level_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in NAMES:
        assert f"  {name} " in out


def test_command_help_and_errors_through_the_single_command_app(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert cli.main(["inspect", "--help"]) == 0
    assert "Usage: vico inspect" in capsys.readouterr().out
    assert cli.main(["inspect"]) == 2
    assert "Missing argument" in capsys.readouterr().err
    assert cli.main(["nosuch"]) == 2
    assert "No such command 'nosuch'" in capsys.readouterr().err


def test_the_console_script_exits_with_the_commands_status_and_all_its_output(
    small_logs: dict[str, Path], tmp_path: Path
) -> None:
    # the console script skips the interpreter's teardown (os._exit): what the command printed
    # to a pipe and wrote to disk is all there, the exit status is the command's, and the
    # atexit handlers (temporary folders among them) ran
    script = (
        "import atexit, sys\n"
        "from vico.replay.cli import console\n"
        "path = sys.argv[1]\n"
        "atexit.register(lambda: open(path, 'w').write('atexit ran'))\n"
        "sys.argv = ['vico', *sys.argv[2:]]\n"
        "console()\n"
    )
    marker = tmp_path / "atexit.txt"
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-c", script, str(marker), "replay", str(small_logs["handheld"]),
         "--localizer", "marker", "--out", str(out), "--quiet"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.rstrip().endswith("report.html") and "ATE rmse" in done.stdout
    assert marker.read_text() == "atexit ran"
    folder = out / "handheld" / "marker"
    assert (folder / "metrics.json").exists() and (folder / "report.html").stat().st_size > 0
    bad = subprocess.run(
        [sys.executable, "-c", script, str(marker), "inspect", str(tmp_path / "missing.mcap")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr.count("\n") == 1 and "missing.mcap" in bad.stderr
