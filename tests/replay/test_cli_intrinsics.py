"""``--intrinsics`` on every command that opens a log, and one preset rule for a symlinked TUM folder.

``vico inspect``, ``vico replay`` and ``vico benchmark`` must give the same intrinsics for the
same folder however it is named on the command line; bad ``--intrinsics`` values are one line
naming the option or the file, exit status 2, and nothing written.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosfixtures import H, W, rng_images

from vico.datasets.calibration import INTRINSICS_PRESETS
from vico.datasets.sim.sample import write_sample_log
from vico.replay.cli import main
from vico.reports import resultsdir as rd

#: The real TUM RGB-D subsets next to the repository (read-only, never copied).
TUM_DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "tum"
REAL_FOLDER = TUM_DATA / "rgbd_dataset_freiburg1_xyz_first150"

FREIBURG1 = INTRINSICS_PRESETS["freiburg1"].scaled(W, H).to_dict()
RESOLVED_SOURCE = "freiburg1 preset (name of the resolved folder rgbd_dataset_freiburg1_x)"


def tum_folder(root: Path, name: str, frames: int = 5) -> Path:
    """A small TUM RGB-D folder: ``frames`` 32x24 colour and depth images at 30 Hz, ground truth at 100 Hz."""
    folder = root / name
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    image, mm = rng_images()
    rgb_lines, depth_lines = ["# color images"], ["# depth maps"]
    t0 = 1305031102.0
    for i in range(frames):
        s = f"{t0 + i / 30:.6f}"
        cv2.imwrite(str(folder / "rgb" / f"{s}.png"), image[:, :, ::-1])
        cv2.imwrite(str(folder / "depth" / f"{s}.png"), (mm * 5).astype(np.uint16))
        rgb_lines.append(f"{s} rgb/{s}.png")
        depth_lines.append(f"{s} depth/{s}.png")
    (folder / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (folder / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    gt = ["# timestamp tx ty tz qx qy qz qw"]
    gt += [f"{t0 - 0.05 + i / 100:.6f} {i * 0.001:.4f} 0 0 0 0 0 1" for i in range(30)]
    (folder / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    return folder


@pytest.fixture
def linked(tmp_path: Path) -> Path:
    """``mylog -> rgbd_dataset_freiburg1_x``: the link's own name names no camera."""
    target = tum_folder(tmp_path, "rgbd_dataset_freiburg1_x")
    link = tmp_path / "mylog"
    link.symlink_to(target, target_is_directory=True)
    return link


@pytest.fixture
def constant_localizer(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Registers the test suite's ``constant`` localizer; returns the marker map it needs."""
    from vico.localizers import registry

    monkeypatch.setitem(registry.BUILTIN, "constant", "dummy_localizer:ConstantLocalizer")
    markers = tmp_path / "markers.yaml"
    markers.write_text("markers:\n  - {id: 0, size_m: 0.1, position: [0, 0, 1]}\n")
    return markers


def plain(table: str) -> str:
    """Printed tables as one line of words (wrapped cells joined, box characters dropped)."""
    return " ".join(table.replace("\u2502", " ").split())


def inspect_json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:  # type: ignore[type-arg]
    capsys.readouterr()  # what earlier commands printed
    assert main(["inspect", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def replayed_summary(log: Path, out: Path, markers: Path, *extra: str) -> dict:  # type: ignore[type-arg]
    code = main(
        [
            "replay",
            str(log),
            "--localizer",
            "constant",
            "--markers",
            str(markers),
            "--law",
            "none",
            "--no-mcap",
            "--out",
            str(out),
            "--quiet",
            *extra,
        ]
    )
    assert code == 0
    (folder,) = out.glob("*/constant")
    return json.loads((folder / rd.LOG_SUMMARY).read_text())


def benchmarked_summary(log: Path, out: Path, markers: Path, *extra: str) -> dict:  # type: ignore[type-arg]
    code = main(
        [
            "benchmark",
            str(log),
            "--localizers",
            "constant",
            "--markers",
            str(markers),
            "--law",
            "none",
            "--no-mcap",
            "--jobs",
            "1",
            "--out",
            str(out),
            "--quiet",
            *extra,
        ]
    )
    assert code == 0
    (folder,) = out.glob("*/constant")
    return json.loads((folder / rd.LOG_SUMMARY).read_text())


# ----------------------------------------------------------------------------- one rule


def test_inspect_replay_and_benchmark_agree_on_a_symlinked_folder(
    linked: Path,
    tmp_path: Path,
    constant_localizer: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    inspected = inspect_json(capsys, str(linked))
    replayed = replayed_summary(linked, tmp_path / "replay", constant_localizer)
    benchmarked = benchmarked_summary(linked, tmp_path / "bench", constant_localizer)
    for summary in (inspected, replayed, benchmarked):
        assert summary["intrinsics"] == FREIBURG1
        assert summary["intrinsics_source"] == RESOLVED_SOURCE
        assert summary["detected"]["camera_info"] == RESOLVED_SOURCE
    # the target itself: the same intrinsics, by its own name
    direct = inspect_json(capsys, str(linked.resolve()))
    assert direct["intrinsics"] == FREIBURG1
    assert direct["intrinsics_source"] == "freiburg1 preset (folder name)"


def test_a_link_named_after_another_camera_wins_in_every_command(
    linked: Path,
    tmp_path: Path,
    constant_localizer: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    named = tmp_path / "scene_freiburg2"
    named.symlink_to(linked.resolve(), target_is_directory=True)
    freiburg2 = INTRINSICS_PRESETS["freiburg2"].scaled(W, H).to_dict()
    inspected = inspect_json(capsys, str(named))
    replayed = replayed_summary(named, tmp_path / "replay", constant_localizer)
    benchmarked = benchmarked_summary(named, tmp_path / "bench", constant_localizer)
    for summary in (inspected, replayed, benchmarked):
        assert summary["intrinsics"] == freiburg2
        assert summary["intrinsics_source"] == "freiburg2 preset (folder name)"


# ----------------------------------------------------------------------------- the option


def test_inspect_says_where_the_intrinsics_came_from(
    linked: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    summary = inspect_json(capsys, str(linked), "--intrinsics", "freiburg2")
    assert summary["intrinsics"] == INTRINSICS_PRESETS["freiburg2"].scaled(W, H).to_dict()
    assert summary["intrinsics_source"] == "given (--intrinsics freiburg2)"
    assert main(["inspect", str(linked), "--intrinsics", "freiburg2"]) == 0
    out = plain(capsys.readouterr().out)
    assert "from given (--intrinsics freiburg2)" in out
    assert main(["inspect", str(linked)]) == 0
    out = plain(capsys.readouterr().out)
    assert f"from {RESOLVED_SOURCE}" in out

    mcap = write_sample_log(tmp_path / "s.mcap", frames=4, size=(32, 24))
    assert inspect_json(capsys, str(mcap))["intrinsics_source"] == "camera_info"
    yaml_file = tmp_path / "cam.yaml"
    yaml_file.write_text(
        "image_width: 32\nimage_height: 24\n"
        "camera_matrix: {rows: 3, cols: 3, data: [40, 0, 15.5, 0, 41, 11.5, 0, 0, 1]}\n"
        "distortion_model: plumb_bob\n"
        "distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n"
    )
    summary = inspect_json(capsys, str(mcap), "--intrinsics", str(yaml_file))
    assert (summary["intrinsics"]["fx"], summary["intrinsics"]["fy"]) == (40.0, 41.0)
    assert summary["intrinsics_source"] == f"given ({yaml_file})"
    summary = inspect_json(capsys, str(mcap), "--intrinsics", "freiburg3")
    assert summary["intrinsics"] == INTRINSICS_PRESETS["freiburg3"].scaled(32, 24).to_dict()


def test_replay_and_benchmark_use_the_given_intrinsics(
    linked: Path, tmp_path: Path, constant_localizer: Path
) -> None:
    freiburg3 = INTRINSICS_PRESETS["freiburg3"].scaled(W, H).to_dict()
    for summary in (
        replayed_summary(linked, tmp_path / "r", constant_localizer, "--intrinsics", "freiburg3"),
        benchmarked_summary(
            linked, tmp_path / "b", constant_localizer, "--intrinsics", "freiburg3"
        ),
    ):
        assert summary["intrinsics"] == freiburg3
        assert summary["intrinsics_source"] == "given (--intrinsics freiburg3)"


def test_evaluate_and_control_accept_the_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mcap = write_sample_log(tmp_path / "s.mcap", frames=10, size=(32, 24))
    assert main(["evaluate", str(mcap), str(mcap), "--json", "--intrinsics", "freiburg1"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["n_matched"] > 0
    code = main(["control", "--poses", str(mcap), "--json", "--intrinsics", "freiburg1"])
    assert code == 0
    assert "e_P_max" in json.loads(capsys.readouterr().out)["control"]


# ----------------------------------------------------------------------------- bad input

BAD_SPECS: dict[str, tuple[Callable[[Path], str], str]] = {
    "unknown preset": (
        lambda p: "freiburg4",
        "--intrinsics freiburg4: neither a preset (freiburg1, freiburg2, freiburg3) nor an existing YAML file",
    ),
    "missing file": (lambda p: str(p / "nope.yaml"), "nope.yaml: no such file (intrinsics YAML)"),
    "corrupt file": (
        lambda p: (p / "bad.yaml").write_text("fx: [1\n") and str(p / "bad.yaml"),
        "bad.yaml: not valid YAML",
    ),
    "no fx": (
        lambda p: (
            (p / "nofx.yaml").write_text("width: 32\nheight: 24\nfy: 1\ncx: 1\ncy: 1\n")
            and str(p / "nofx.yaml")
        ),
        "nofx.yaml: no fx (expected width, height, fx, fy, cx, cy",
    ),
    "other size": (
        lambda p: (
            (p / "vga.yaml").write_text(
                "width: 640\nheight: 480\nfx: 500\nfy: 500\ncx: 320\ncy: 240\n"
            )
            and str(p / "vga.yaml")
        ),
        "vga.yaml: intrinsics for 640x480 images, but the log's images are 32x24",
    ),
}


def _commands(log: Path, out: Path) -> dict[str, list[str]]:
    return {
        "inspect": ["inspect", str(log)],
        "replay": ["replay", str(log), "--localizer", "marker", "--out", str(out), "--quiet"],
        "benchmark": [
            "benchmark",
            str(log),
            "--localizers",
            "marker",
            "--out",
            str(out),
            "--quiet",
        ],
        "evaluate": ["evaluate", str(log), str(log), "--out", str(out / "metrics.json")],
        "control": ["control", "--poses", str(log), "--out", str(out)],
    }


#: (command, bad spec): the image size is checked where images are read, so a file of another
#: size is bad input to inspect and replay, a failed cell in a benchmark (below), and unused by
#: evaluate and control, which read poses only.
BAD_CASES = [
    (command, bad)
    for command in ("inspect", "replay", "benchmark", "evaluate", "control")
    for bad in BAD_SPECS
    if bad != "other size" or command in ("inspect", "replay")
]


@pytest.mark.parametrize(("command", "bad"), BAD_CASES)
def test_bad_intrinsics_are_one_line_exit_2_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str, bad: str
) -> None:
    log = write_sample_log(tmp_path / "s.mcap", frames=4, size=(32, 24))
    make, message = BAD_SPECS[bad]
    spec = make(tmp_path)
    out = tmp_path / "out"
    assert main([*_commands(log, out)[command], "--intrinsics", spec]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert message in lines[0]
    assert "Traceback" not in captured.err
    assert not out.exists() or not any(out.rglob("*"))


def test_a_benchmark_cell_whose_log_does_not_fit_the_given_file_fails(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = write_sample_log(tmp_path / "s.mcap", frames=4, size=(32, 24))
    _, message = BAD_SPECS["other size"]
    spec = BAD_SPECS["other size"][0](tmp_path)
    code = main(
        [
            *("benchmark", str(log), "--localizers", "marker", "--out", str(tmp_path / "b")),
            *("--quiet", "--intrinsics", spec),
        ]
    )
    assert code == 1
    row = json.loads((tmp_path / "b" / rd.BENCHMARK_JSON).read_text())[0]
    assert row["status"] == "failed"
    assert message in row["error"]


# ----------------------------------------------------------------------------- real data


@pytest.mark.skipif(
    not REAL_FOLDER.is_dir(), reason=f"the TUM RGB-D samples are not at {TUM_DATA.resolve()}"
)
def test_real_freiburg1_folder_through_a_symlink(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from vico.datasets.logs import open_log
    from vico.replay.benchmark import plan_cells
    from vico.replay.run import ReplayOptions

    link = tmp_path / "mylog"
    link.symlink_to(REAL_FOLDER.resolve(), target_is_directory=True)
    published = INTRINSICS_PRESETS["freiburg1"].to_dict()  # the images are 640x480
    by_name = inspect_json(capsys, str(link))
    assert by_name["intrinsics"] == published
    assert by_name["intrinsics_source"] == (
        "freiburg1 preset (name of the resolved folder rgbd_dataset_freiburg1_xyz_first150)"
    )
    given = inspect_json(capsys, str(link), "--intrinsics", "freiburg1")
    assert given["intrinsics"] == published
    assert given["intrinsics_source"] == "given (--intrinsics freiburg1)"
    (cell,) = plan_cells([link], ["marker"], ReplayOptions())
    with open_log(cell.log, cell.options.log_options) as log:  # what a benchmark cell opens
        assert log.intrinsics() == INTRINSICS_PRESETS["freiburg1"]
        assert log.intrinsics_source() == by_name["intrinsics_source"]


def test_inspect_says_which_shutter_the_colour_and_depth_cameras_have(
    linked: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], constant_localizer: Path
) -> None:
    """A freiburg folder (through the same naming rule as its intrinsics) is a Kinect's rolling
    shutter, in inspect and in a replay's results; a log that does not say is reported as not
    known."""
    summary = inspect_json(capsys, str(linked))
    assert summary["colour_readout"]["seconds"] == 0.028
    assert "Kinect v1" in summary["colour_readout"]["source"]
    assert summary["depth_readout"]["seconds"] == 0.028
    assert "infrared" in summary["depth_readout"]["source"]
    assert main(["inspect", str(linked)]) == 0
    out = plain(capsys.readouterr().out)
    assert "colour shutter rolling, readout 28 ms (Kinect v1" in out
    assert "depth shutter rolling, readout 28 ms (Kinect v1 / Xtion infrared" in out
    plain_folder = tum_folder(tmp_path, "my_recording")
    assert inspect_json(capsys, str(plain_folder))["colour_readout"]["seconds"] is None
    assert main(["inspect", str(plain_folder)]) == 0
    out = plain(capsys.readouterr().out)
    assert "vico assumes a global shutter (--localizer-set readout_ms=MS" in out
    assert "vico assumes a global shutter (--localizer-set depth_readout_ms=MS" in out
    out = tmp_path / "out"
    summary = replayed_summary(linked, out, constant_localizer)
    assert summary["colour_readout"]["seconds"] == 0.028
    (folder,) = out.glob("*/constant")
    config = json.loads((folder / "config.json").read_text())
    assert config["colour_readout"] == summary["colour_readout"]
    assert config["depth_readout"] == summary["depth_readout"]
