"""Rolling-shutter correction: de-skewed measurements, orb-vo on rolling-shutter images, and
the readout time a log gives its localizers."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from vico.datasets.errors import LocalizerError
from vico.datasets.geometry import so3_exp, so3_log
from vico.datasets.logs import open_log
from vico.datasets.sim.render import Renderer, SensorModel
from vico.datasets.sim.scenarios import plan_scenario
from vico.datasets.sim.scene import build_scene
from vico.datasets.types import CameraIntrinsics, RGBDFrame, Status
from vico.localizers import LocalizerContext, build_localizer
from vico.localizers.orb_vo import OrbVoLocalizer
from vico.localizers.rolling_shutter import (
    KINECT_READOUT_S,
    deskew_pixels,
    deskew_points,
    row_offsets_s,
)

K = CameraIntrinsics(320, 240, 262.0, 262.0, 159.5, 119.5)
OMEGA = np.array([0.4, 1.5, -0.3])  # body-frame rate [rad/s]


def rolling_observation(
    K: CameraIntrinsics, X_cam_mid: np.ndarray, readout_s: float, omega: np.ndarray
) -> np.ndarray:
    """Pixels of camera-frame points (middle row's frame) seen by a rolling shutter turning at
    ``omega``: each row ``v`` is read at ``tau(v)``, when the camera is ``exp(omega tau)``
    further on, so a point is seen in the row where its own projection lands (solved by
    fixed-point iteration)."""
    dist = np.asarray(K.distortion, dtype=np.float64) if K.distortion else None
    uv = np.zeros((X_cam_mid.shape[0], 2))
    v = np.full(X_cam_mid.shape[0], K.height / 2.0)
    for _ in range(50):
        tau = row_offsets_s(v, K.height, readout_s)
        for i, (X, t) in enumerate(zip(X_cam_mid, tau, strict=True)):
            R = so3_exp(omega * t)  # camera at row time, in the middle row's frame
            Xc = R.T @ X
            uv[i] = cv2.projectPoints(Xc[None], np.zeros(3), np.zeros(3), K.K, dist)[0].reshape(2)
        v = uv[:, 1].copy()
    return uv


def points_in_view(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    uv = rng.uniform([20, 20], [K.width - 20, K.height - 20], (n, 2))
    z = rng.uniform(0.8, 3.0, n)
    return np.column_stack([(uv[:, 0] - K.cx) / K.fx * z, (uv[:, 1] - K.cy) / K.fy * z, z])


def test_row_offsets_are_zero_at_the_middle_row_and_span_the_readout() -> None:
    tau = row_offsets_s([0.0, 120.0, 240.0], 240, 0.028)
    np.testing.assert_allclose(tau, [-0.014, 0.0, 0.014])


@pytest.mark.parametrize("distortion", [(), (0.26, -0.95, -0.005, 0.003, 1.16)])
def test_deskewed_pixels_are_the_global_shutter_projection(distortion: tuple[float, ...]) -> None:
    """Known answer: the rolling-shutter pixels of a turning camera, de-skewed, are the pinhole
    projection at the middle row's pose (pure rotation, constant rate: exact)."""
    Kd = CameraIntrinsics(K.width, K.height, K.fx, K.fy, K.cx, K.cy, distortion=distortion)
    X = points_in_view(40, 1)
    seen = rolling_observation(Kd, X, KINECT_READOUT_S, OMEGA)
    truth = np.column_stack([K.fx * X[:, 0] / X[:, 2] + K.cx, K.fy * X[:, 1] / X[:, 2] + K.cy])
    skew = np.linalg.norm(seen - truth, axis=1) if not distortion else None
    if skew is not None:  # the effect is real: several pixels at the top and bottom rows
        assert skew.max() > 3.0
    np.testing.assert_allclose(deskew_pixels(Kd, seen, KINECT_READOUT_S, OMEGA), truth, atol=1e-6)
    # no readout or no rotation: only the lens distortion is removed
    if not distortion:
        np.testing.assert_allclose(deskew_pixels(K, seen, 0.0, OMEGA), seen, atol=1e-9)
        np.testing.assert_allclose(deskew_pixels(K, seen, 0.028, np.zeros(3)), seen, atol=1e-9)


def test_deskewed_points_are_the_middle_rows_points() -> None:
    X = points_in_view(30, 2)
    seen = rolling_observation(K, X, KINECT_READOUT_S, OMEGA)
    tau = row_offsets_s(seen[:, 1], K.height, KINECT_READOUT_S)
    measured = np.array([so3_exp(OMEGA * t).T @ x for x, t in zip(X, tau, strict=True)])
    np.testing.assert_allclose(
        deskew_points(K, seen, measured, KINECT_READOUT_S, OMEGA), X, atol=1e-12
    )


# -- orb-vo on rendered rolling-shutter images

READOUT_S = 0.030
BANDS = 16  # rows rendered at one pose each


def turn(t: float) -> np.ndarray:
    """The camera's rotation at ``t`` [s]: about a fixed axis, its rate swinging as a hand-held
    camera's does, ``|OMEGA| cos(2 pi t / 0.8 s)`` (like fr1_rpy's, up to 1.6 rad/s)."""
    period = 0.8
    angle = np.linalg.norm(OMEGA) * period / (2 * math.pi) * math.sin(2 * math.pi * t / period)
    return so3_exp(OMEGA / np.linalg.norm(OMEGA) * angle)


@pytest.fixture(scope="module")
def turning() -> list[tuple[RGBDFrame, np.ndarray]]:
    """320x240 frames of the default scene at 30 Hz, the camera turning (:func:`turn`), each image
    read by a rolling shutter of 30 ms (16 bands of rows, each rendered at its own time), with
    the true pose of its middle row."""
    renderer = Renderer(build_scene(), K, SensorModel.ideal())
    T0 = np.asarray(plan_scenario("slow-static", 4.0, 0).path.sample(np.array([0.0])).poses()[0])
    rows = K.height // BANDS
    out = []
    for k in range(12):
        t_mid = k / 30.0
        mid = np.eye(4)
        mid[:3, :3] = turn(t_mid)
        rgb = np.zeros((K.height, K.width, 3), np.uint8)
        depth = np.zeros((K.height, K.width), np.float32)
        for b in range(BANDS):
            tau = float(row_offsets_s(b * rows + rows / 2.0, K.height, READOUT_S))
            step = np.eye(4)
            step[:3, :3] = turn(t_mid + tau)
            r = renderer.render(T0 @ step)
            rgb[b * rows : (b + 1) * rows] = r.rgb[b * rows : (b + 1) * rows]
            depth[b * rows : (b + 1) * rows] = r.depth_m[b * rows : (b + 1) * rows]
        out.append((RGBDFrame(round(t_mid * 1e9), rgb, depth, K), mid))
    return out


#: The readout fields of each localizer that corrects rolling shutters.
READOUT_FIELDS = {"orb-vo": ("readout_ms",), "rgbd-odometry": ("readout_ms", "depth_readout_ms")}


def rotation_errors(
    name: str, readout_ms: float, frames: list[tuple[RGBDFrame, np.ndarray]]
) -> np.ndarray:
    """Each frame's rotation error [deg] of localizer ``name`` with its readouts at ``readout_ms``."""
    config = dict.fromkeys(READOUT_FIELDS[name], readout_ms)
    loc = build_localizer(name, config, LocalizerContext(intrinsics=K))
    errors = []
    for frame, truth in frames:
        e = loc.update_frame(frame)
        assert e.status is Status.TRACKING
        errors.append(np.linalg.norm(so3_log(truth[:3, :3].T @ e.T_world_cam[:3, :3])))
    return np.degrees(np.array(errors))


@pytest.mark.parametrize(
    ("name", "most_deg", "drift"),
    [
        # measured: at most 0.19 deg corrected; uncorrected 2.6 deg after 11 frames
        ("orb-vo", 0.3, 5.0),
        # measured: at most 0.49 deg corrected (its rates are the mean of the last step, half
        # a frame behind a rate that swings); uncorrected 2.8 deg after 11 frames
        ("rgbd-odometry", 0.7, 4.0),
    ],
)
def test_the_readout_keeps_the_middle_rows_pose_of_a_rolling_shutter_camera(
    turning: list[tuple[RGBDFrame, np.ndarray]], name: str, most_deg: float, drift: float
) -> None:
    """A global-shutter model drifts on rolling-shutter images of a camera whose rate changes
    (the skew of the keyframe and of the frame differ); with the readout time it keeps the
    middle row's pose (orb-vo de-skews its features, rgbd-odometry its colour and depth
    images, with the rates of its first registration)."""
    corrected = rotation_errors(name, READOUT_S * 1e3, turning)
    uncorrected = rotation_errors(name, 0.0, turning)
    assert corrected.max() < most_deg, corrected
    assert uncorrected[-1] > drift * corrected.max(), (uncorrected, corrected)


# -- the readout a log gives


def test_the_readouts_come_from_the_log_unless_configured(tmp_path: Path) -> None:
    """orb-vo's colour readout and rgbd-odometry's colour and depth readouts: the log's (a
    freiburg folder's Kinect, none for another folder, a global shutter for vico's renders)
    unless configured; a bad value is rejected by name."""
    from vico.datasets.sim.generate import GenerateOptions, generate_log

    def readouts(context: LocalizerContext, config: dict[str, float]) -> tuple[float, float]:
        loc = build_localizer("rgbd-odometry", config, context)
        return loc.colour_readout_s, loc.depth_readout_s  # type: ignore[attr-defined]

    tum = tmp_path / "rgbd_dataset_freiburg1_desk"
    rendered = tmp_path / "rendered.mcap"
    write_tiny_tum(tum)
    with open_log(tum) as log:
        context = LocalizerContext.from_log(log)
    assert context.colour_readout_s == KINECT_READOUT_S
    assert "Kinect v1" in (context.colour_readout_source or "")
    assert context.depth_readout_s == KINECT_READOUT_S
    assert "infrared" in (context.depth_readout_source or "")
    assert build_localizer("orb-vo", {}, context).readout_s == KINECT_READOUT_S  # type: ignore[attr-defined]
    assert build_localizer("orb-vo", {"readout_ms": 0}, context).readout_s == 0.0  # type: ignore[attr-defined]
    assert build_localizer("orb-vo", {"readout_ms": 12.5}, context).readout_s == 0.0125  # type: ignore[attr-defined]
    assert readouts(context, {}) == (KINECT_READOUT_S, KINECT_READOUT_S)
    assert readouts(context, {"readout_ms": 0, "depth_readout_ms": 12.5}) == (0.0, 0.0125)
    # a TUM folder of another camera does not say
    other = tmp_path / "my_recording"
    write_tiny_tum(other)
    with open_log(other) as log:
        assert log.colour_readout()[0] is None
        assert log.depth_readout()[0] is None
        assert build_localizer("orb-vo", {}, LocalizerContext.from_log(log)).readout_s == 0.0  # type: ignore[attr-defined]
        assert readouts(LocalizerContext.from_log(log), {}) == (0.0, 0.0)
    # vico's renders are a global shutter
    generate_log(rendered, GenerateOptions("slow-static", duration_s=0.2, width=160, height=120))
    with open_log(rendered) as log:
        assert log.colour_readout() == (0.0, "vico's renderer (a global shutter)")
        assert log.depth_readout() == (0.0, "vico's renderer (a global shutter)")
    with pytest.raises(LocalizerError, match="readout_ms"):
        build_localizer("orb-vo", {"readout_ms": math.inf}, context)
    for name in ("readout_ms", "depth_readout_ms"):
        for bad in (math.nan, 1500.0):
            with pytest.raises(LocalizerError, match=name):
                build_localizer("rgbd-odometry", {name: bad}, context)
    assert isinstance(build_localizer("orb-vo", {}, context), OrbVoLocalizer)


def write_tiny_tum(folder: Path) -> None:
    """A TUM RGB-D folder of three black 64x48 frames (only its layout matters here)."""
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    rgb_lines, depth_lines = [], []
    for i in range(3):
        stamp = f"{1000 + i / 30:.6f}"
        cv2.imwrite(str(folder / "rgb" / f"{stamp}.png"), np.zeros((48, 64, 3), np.uint8))
        cv2.imwrite(str(folder / "depth" / f"{stamp}.png"), np.full((48, 64), 5000, np.uint16))
        rgb_lines.append(f"{stamp} rgb/{stamp}.png")
        depth_lines.append(f"{stamp} depth/{stamp}.png")
    (folder / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (folder / "depth.txt").write_text("\n".join(depth_lines) + "\n")


TUM = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "tum"


@pytest.mark.skipif(not TUM.is_dir(), reason=f"the real TUM RGB-D subsets are not at {TUM}")
@pytest.mark.parametrize("step", [1, 2])
def test_the_readout_halves_orb_vo_error_on_real_fast_rotation(tmp_path: Path, step: int) -> None:
    """The first 60 frames of fr1_rpy (a Kinect v1 turning at up to 2.7 rad/s): with the
    folder's readout (28 ms) orb-vo's ATE is at most 0.7 of the global-shutter model's
    (measured 1.36 against 3.07 cm every frame, 1.27 against 3.00 every 2nd)."""
    ates = real_ates("rgbd_dataset_freiburg1_rpy_first90", step, 60, "orb-vo", tmp_path)
    assert ates[0] < 0.7 * ates[1], ates


def real_ates(sequence: str, step: int, frames: int, name: str, tmp_path: Path) -> list[float]:
    """The ATE [m] (SE(3) alignment) of localizer ``name`` on every ``step``-th of the first
    ``frames`` frames of a real subset, with the folder's readouts and with readouts 0."""
    from vico.datasets.reader_tum import write_frame_subset
    from vico.replay.pipeline import run_localizer
    from vico.reports import EvalOptions, evaluate

    folder = write_frame_subset(TUM / sequence, tmp_path / f"{sequence}_every{step}", step, frames)
    ates = []
    for readout_ms in (-1.0, 0.0):
        with open_log(folder) as log:
            gt = log.ground_truth()
            config = dict.fromkeys(READOUT_FIELDS[name], readout_ms)
            loc = build_localizer(name, config, LocalizerContext.from_log(log))
            run = run_localizer(log, loc)
        assert all(e.status is Status.TRACKING for e in run.estimates)
        metrics = evaluate(gt, run.estimates, EvalOptions(align="se3")).to_metrics()  # type: ignore[arg-type]
        ates.append(float(metrics["ape"]["trans_part"]["rmse"]))
    return ates


# -- rgbd-odometry: the rows of colour and depth moved to the middle row's pose


def rolling_frame(
    renderer: Renderer, T_mid: np.ndarray, omega: np.ndarray, v: np.ndarray, readout_s: float
) -> RGBDFrame:
    """A 320x240 frame read by a rolling shutter (``BANDS`` bands of rows, each rendered at its
    own time) while the camera moves at the body-frame rates ``omega``, ``v`` from ``T_mid``
    (the middle row's pose)."""
    rows = K.height // BANDS
    rgb = np.zeros((K.height, K.width, 3), np.uint8)
    depth = np.zeros((K.height, K.width), np.float32)
    for b in range(BANDS):
        tau = float(row_offsets_s(b * rows + rows / 2.0, K.height, readout_s))
        step = np.eye(4)
        step[:3, :3] = so3_exp(omega * tau)
        step[:3, 3] = v * tau
        r = renderer.render(T_mid @ step)
        rgb[b * rows : (b + 1) * rows] = r.rgb[b * rows : (b + 1) * rows]
        depth[b * rows : (b + 1) * rows] = r.depth_m[b * rows : (b + 1) * rows]
    return RGBDFrame(0, rgb, depth, K)


def test_rgbd_odometry_deskews_colour_and_depth_to_the_middle_rows_pose() -> None:
    """Known answer: a rolling-shutter frame of a camera turning at 1.6 rad/s and moving at
    0.5 m/s, de-skewed with its rates, is the global-shutter frame at the middle row's pose, to
    a small fraction of the skew the shutter made (depth and intensity alike)."""
    from vico.localizers.rgbd_odometry import Skew, _Camera

    renderer = Renderer(build_scene(), K, SensorModel.ideal())
    T0 = np.asarray(plan_scenario("slow-static", 4.0, 0).path.sample(np.array([0.0])).poses()[0])
    v = np.array([0.3, -0.2, 0.35])
    rolling = rolling_frame(renderer, T0, OMEGA, v, READOUT_S)
    still = renderer.render(T0)
    camera = _Camera(K, K.width, (10, 10, 10), 40)
    _, truth = camera.images(RGBDFrame(0, still.rgb, still.depth_m, K), 0.07)
    grey_truth = cv2.cvtColor(still.rgb, cv2.COLOR_RGB2GRAY).astype(float)

    def errors(skew: Skew | None) -> tuple[float, float]:
        rgb, depth = camera.images(rolling, 0.07, skew)
        assert rgb is not None
        both = np.isfinite(depth) & np.isfinite(truth)
        assert both.mean() > 0.8  # the re-rendering leaves no holes beyond the borders
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(float)
        inner = (slice(12, -12), slice(12, -12))  # the pixels every row of the skew keeps
        return (
            float(np.median(np.abs(depth - truth)[both])),
            float(np.mean(np.abs(grey - grey_truth)[inner])),
        )

    depth_skewed, grey_skewed = errors(None)
    depth_fixed, grey_fixed = errors(Skew(OMEGA, v, READOUT_S, READOUT_S))
    # measured 1.6 against 5.8 mm: what is left is the re-rendering's rounding to whole pixels
    assert depth_fixed < 0.35 * depth_skewed, (depth_fixed, depth_skewed)
    assert grey_fixed < 0.5 * grey_skewed, (grey_fixed, grey_skewed)
    # a global shutter (readouts 0) leaves the images as they are
    rgb0, depth0 = camera.images(rolling, 0.07, Skew(OMEGA, v, 0.0, 0.0))
    rgb1, depth1 = camera.images(rolling, 0.07)
    np.testing.assert_array_equal(rgb0, rgb1)
    np.testing.assert_array_equal(depth0, depth1)


def test_fill_cracks_closes_one_pixel_gaps_between_agreeing_neighbours() -> None:
    from vico.localizers.rgbd_odometry import _fill_cracks

    nan = np.nan
    depth = np.array(
        [
            [1.0, 1.0, 1.0, 1.0],
            [1.0, nan, 2.0, 1.0],  # (1, 1): left 1.0 and right 2.0 disagree; above/below agree
            [1.0, 1.2, nan, 3.0],  # (2, 2): left 1.2, right 3.0 disagree; above 2.0, below 2.2
            [1.0, 1.0, 2.2, 1.0],
        ],
        np.float32,
    )
    out = _fill_cracks(depth, 0.25)
    assert out[1, 1] == pytest.approx(1.1)  # above 1.0 and below 1.2 agree within 0.25
    assert out[2, 2] == pytest.approx(2.1)  # above 2.0 and below 2.2
    strict = _fill_cracks(depth, 0.1)
    assert np.isnan(strict[1, 1]) and np.isnan(strict[2, 2])  # neighbours too far apart
    np.testing.assert_array_equal(
        np.isnan(_fill_cracks(np.full((3, 3), nan, np.float32), 1.0)), True
    )


@pytest.mark.skipif(not TUM.is_dir(), reason=f"the real TUM RGB-D subsets are not at {TUM}")
@pytest.mark.parametrize(
    ("name", "step", "frames"),
    [
        ("rgbd_dataset_freiburg1_xyz_first150", 2, 110),
        ("rgbd_dataset_freiburg1_rpy_first90", 2, 90),
    ],
)
def test_the_readouts_lower_rgbd_odometry_error_on_real_motion(
    tmp_path: Path, name: str, step: int, frames: int
) -> None:
    """Real Kinect v1 frames, every 2nd (fr1_xyz's first 110 frames, its fastest turn among
    them; fr1_rpy's 90): with the folder's readouts rgbd-odometry's ATE is lower than the
    global-shutter model's by a quarter (measured 0.65 against 1.09 cm and 3.14 against
    5.53 cm)."""
    ates = real_ates(name, step, frames, "rgbd-odometry", tmp_path)
    assert ates[0] < 0.75 * ates[1], ates


def test_rgbd_odometry_registers_again_only_for_a_skew_of_half_a_pixel_or_more(
    turning: list[tuple[RGBDFrame, np.ndarray]], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Known answer for the skew in pixels (focal length times the rate times half the
    readout); a still camera's frame is prepared once, a turning camera's twice."""
    import dataclasses

    from vico.localizers.rgbd_odometry import RgbdOdometryLocalizer, Skew

    loc = build_localizer(
        "rgbd-odometry",
        {"readout_ms": READOUT_S * 1e3, "depth_readout_ms": READOUT_S * 1e3},
        LocalizerContext(intrinsics=K),
    )
    assert isinstance(loc, RgbdOdometryLocalizer)
    frame = turning[0][0]
    prepared = loc.prepare(frame)
    skew = Skew(np.array([0.0, 0.1, 0.0]), np.zeros(3), READOUT_S, READOUT_S)
    assert loc._skew_px(prepared, skew) == pytest.approx(K.fx * 0.1 * 0.5 * READOUT_S)  # type: ignore[arg-type]
    calls: list[int] = []
    original = RgbdOdometryLocalizer._prepare

    def counted(self: RgbdOdometryLocalizer, f: RGBDFrame, s: Skew | None = None) -> object:
        calls.append(f.stamp_ns)
        return original(self, f, s)

    monkeypatch.setattr(RgbdOdometryLocalizer, "_prepare", counted)
    loc.update_frame(frame)
    loc.update_frame(dataclasses.replace(frame, stamp_ns=frame.stamp_ns + 33_000_000))
    assert calls == [frame.stamp_ns, frame.stamp_ns + 33_000_000]  # still: prepared once each
    calls.clear()
    loc.reset()
    for f, _ in turning[:2]:
        loc.update_frame(f)
    # turning: the second frame again, and the first (the keyframe) de-skewed with its rates
    assert sorted(calls) == sorted(
        [
            turning[0][0].stamp_ns,
            turning[1][0].stamp_ns,
            turning[0][0].stamp_ns,
            turning[1][0].stamp_ns,
        ]
    ), calls
