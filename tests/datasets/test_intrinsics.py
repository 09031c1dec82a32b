"""``load_intrinsics``: presets, ROS camera_info YAML, the flat YAML layout, and every bad input naming its file."""

from __future__ import annotations

from pathlib import Path

import pytest

from vico.datasets.calibration import (
    INTRINSICS_PRESETS,
    PRESET_SIZE,
    fit_intrinsics,
    is_intrinsics_preset,
    load_intrinsics,
    preset_intrinsics,
)
from vico.datasets.errors import LogError
from vico.datasets.logs import LogOptions
from vico.datasets.types import CameraIntrinsics

#: What ``camera_calibration`` (ROS) writes, for a Kinect-sized camera.
CAMERA_INFO_YAML = """\
image_width: 640
image_height: 480
camera_name: kinect_rgb
camera_matrix:
  rows: 3
  cols: 3
  data: [517.3, 0.0, 318.6, 0.0, 516.5, 255.3, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [517.3, 0.0, 318.6, 0.0, 0.0, 516.5, 255.3, 0.0, 0.0, 0.0, 1.0, 0.0]
"""


def write(tmp_path: Path, text: str, name: str = "cam.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_presets_are_the_published_calibrations_at_640x480() -> None:
    assert PRESET_SIZE == (640, 480)
    assert set(INTRINSICS_PRESETS) == {"freiburg1", "freiburg2", "freiburg3"}
    k = load_intrinsics("freiburg1")
    assert (k.width, k.height, k.fx, k.fy, k.cx, k.cy) == (640, 480, 517.3, 516.5, 318.6, 255.3)
    assert k.distortion == (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)
    assert load_intrinsics("freiburg2").fx == 520.9
    assert load_intrinsics("freiburg3").distortion == ()
    assert load_intrinsics(" Freiburg3 ") == INTRINSICS_PRESETS["freiburg3"]
    assert is_intrinsics_preset("FREIBURG2")
    assert not is_intrinsics_preset("freiburg4")
    assert not is_intrinsics_preset(Path("freiburg1"))  # a Path is always a file


def test_a_preset_is_scaled_to_the_image_size() -> None:
    k = preset_intrinsics("freiburg1", (320, 240))
    assert (k.width, k.height) == (320, 240)
    assert k.fx == pytest.approx(517.3 / 2)
    assert k.cx == pytest.approx((318.6 + 0.5) / 2 - 0.5)
    assert k.distortion == INTRINSICS_PRESETS["freiburg1"].distortion
    assert load_intrinsics("freiburg1", (640, 480)) is INTRINSICS_PRESETS["freiburg1"]


def test_ros_camera_info_yaml(tmp_path: Path) -> None:
    k = load_intrinsics(write(tmp_path, CAMERA_INFO_YAML))
    assert k == CameraIntrinsics(
        640,
        480,
        517.3,
        516.5,
        318.6,
        255.3,
        "plumb_bob",
        (0.2624, -0.9531, -0.0054, 0.0026, 1.1633),
    )
    assert load_intrinsics(write(tmp_path, CAMERA_INFO_YAML), (640, 480)) == k
    k = load_intrinsics(
        write(
            tmp_path,
            "image_width: 64\nimage_height: 48\n"
            "camera_matrix: {rows: 3, cols: 3, data: [50, 0, 32, 0, 51, 24, 0, 0, 1]}\n",
        )
    )
    assert k == CameraIntrinsics(64, 48, 50, 51, 32, 24, "plumb_bob", ())
    k = load_intrinsics(
        write(
            tmp_path,
            "image_width: 64\nimage_height: 48\ndistortion_model: equidistant\n"
            "camera_matrix: {data: [50, 0, 32, 0, 51, 24, 0, 0, 1]}\n"
            "distortion_coefficients: {data: [0.1, 0.01, 0.0, 0.0]}\n",
        )
    )
    assert k.distortion_model == "equidistant"
    assert k.distortion == (0.1, 0.01, 0.0, 0.0)


def test_flat_yaml(tmp_path: Path) -> None:
    k = load_intrinsics(
        write(tmp_path, "width: 320\nheight: 240\nfx: 260\nfy: 261.5\ncx: 159.5\ncy: 119.5\n")
    )
    assert k == CameraIntrinsics(320, 240, 260, 261.5, 159.5, 119.5, "plumb_bob", ())
    k = load_intrinsics(
        write(
            tmp_path,
            "width: 320\nheight: 240\nfx: 260\nfy: 260\ncx: 160\ncy: 120\n"
            "distortion_model: rational_polynomial\ndistortion: [0.1, -0.2, 0, 0, 0.01, 0, 0, 0]\n",
        )
    )
    assert k.distortion_model == "rational_polynomial"
    assert k.distortion == (0.1, -0.2, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0)


def test_a_file_must_have_the_image_size_of_the_log(tmp_path: Path) -> None:
    path = write(tmp_path, CAMERA_INFO_YAML)
    with pytest.raises(
        LogError,
        match=r"cam\.yaml: intrinsics for 640x480 images, but the log's images are 320x240",
    ):
        load_intrinsics(path, (320, 240))
    k = INTRINSICS_PRESETS["freiburg2"]
    assert fit_intrinsics(k, (640, 480), scale=False, source="x") is k
    assert fit_intrinsics(k, (64, 48), scale=True, source="x") == k.scaled(64, 48)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("width: 640\nheight: 480\nfy: 500\ncx: 320\ncy: 240\n", r"cam\.yaml: no fx \(expected"),
        ("width: 640\nheight: 480\n", r"cam\.yaml: no fx, fy, cx, cy \(expected"),
        ("fx: [1\n", r"cam\.yaml: not valid YAML"),
        ("", r"cam\.yaml: expected a mapping"),
        ("- 1\n- 2\n", r"cam\.yaml: expected a mapping"),
        (
            "width: 640\nheight: 480\nfx: abc\nfy: 500\ncx: 320\ncy: 240\n",
            r"cam\.yaml: fx is not a number: 'abc'",
        ),
        (
            "width: 640.5\nheight: 480\nfx: 500\nfy: 500\ncx: 320\ncy: 240\n",
            r"cam\.yaml: width is not a whole number of pixels",
        ),
        (
            "width: 640\nheight: 480\nfx: -5\nfy: 500\ncx: 320\ncy: 240\n",
            r"cam\.yaml: degenerate intrinsics: focal lengths",
        ),
        (
            "width: 640\nheight: 480\nfx: 500\nfy: 500\ncx: 320\ncy: 240\ndistortion: [a, b]\n",
            r"cam\.yaml: distortion is not a list of numbers",
        ),
        (
            "width: 640\nheight: 480\nfx: 500\nfy: 500\ncx: 320\ncy: 240\ndistortion_model: 3\n",
            r"cam\.yaml: distortion_model is not a name",
        ),
        (
            "image_width: 640\nimage_height: 480\ncamera_matrix: {data: [1, 2, 3]}\n",
            r"cam\.yaml: camera_matrix has 3 values, not 9",
        ),
        ("image_width: 640\nimage_height: 480\n", r"cam\.yaml: no camera_matrix"),
        (
            "image_height: 480\ncamera_matrix: {data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}\n",
            r"cam\.yaml: no image_width",
        ),
        (
            "image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3}\n",
            r"cam\.yaml: camera_matrix has no data list",
        ),
    ],
)
def test_bad_files_name_the_file_and_the_problem(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(LogError, match=message) as info:
        load_intrinsics(path)
    assert "\n" not in str(info.value)


def test_missing_files_and_unknown_presets(tmp_path: Path) -> None:
    with pytest.raises(LogError, match=r"missing\.yaml: no such file \(intrinsics YAML\)"):
        load_intrinsics(tmp_path / "missing.yaml")
    with pytest.raises(
        LogError,
        match=r"--intrinsics freiburg4: neither a preset \(freiburg1, freiburg2, freiburg3\) nor an existing YAML file",
    ):
        load_intrinsics("freiburg4")
    with pytest.raises(LogError, match=r"--intrinsics kinect: unknown preset"):
        preset_intrinsics("kinect")
    with pytest.raises(LogError, match=r"is a folder, not a file"):
        load_intrinsics(tmp_path)


def test_log_options_carry_the_source(tmp_path: Path) -> None:
    options = LogOptions().with_intrinsics("Freiburg2")
    assert options.intrinsics == INTRINSICS_PRESETS["freiburg2"]
    assert options.intrinsics_source == "--intrinsics freiburg2"
    assert options.scale_intrinsics
    path = write(tmp_path, CAMERA_INFO_YAML)
    options = LogOptions(depth_scale_m=0.001).with_intrinsics(path)
    assert options.intrinsics is not None and options.intrinsics.fx == 517.3
    assert options.intrinsics_source == str(path)
    assert not options.scale_intrinsics
    assert options.depth_scale_m == 0.001
    assert LogOptions().with_intrinsics(None) == LogOptions()
