"""The depth time offset: measured from the images, applied before pairing, given by option."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vico.datasets import depth_sync
from vico.datasets.errors import DataError
from vico.datasets.logs import LogOptions, open_log
from vico.datasets.reader_tum import write_frame_subset
from vico.datasets.types import RGBDFrame

W, H, F = 320, 240, 260.0
PERIOD_S = 1 / 30
#: Depth planes of the scene: a textured panel in front of a textured wall [m].
NEAR_Z, FAR_Z = 1.2, 3.0


def _texture(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """A smooth, aperiodic intensity pattern on a plane (values 0..1)."""
    rng = np.random.default_rng(seed)
    out = np.zeros_like(x)
    for _ in range(6):
        kx, ky, ph = rng.uniform(3, 12), rng.uniform(3, 12), rng.uniform(0, 2 * np.pi)
        out += np.sin(kx * x + ky * y + ph)
    return 0.5 + out / 12


def render(t: float) -> tuple[np.ndarray, np.ndarray]:
    """Colour (uint8 RGB) and depth [m] of the scene at time ``t``: the camera pans (yaw up to
    0.9 rad/s) and slides sideways (up to 0.5 m/s), looking down +z."""
    yaw = 0.15 * np.sin(2 * np.pi * t / 1.0)
    x_cam = 0.08 * np.sin(2 * np.pi * t / 1.0 + 1.0)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    bx, by = (u - W / 2) / F, (v - H / 2) / F
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dz = c * bx + s, -s * bx + c  # the ray turned by the yaw
    dy = by
    near_t = NEAR_Z / dz
    nx, ny = x_cam + near_t * dx, near_t * dy
    on_panel = (np.abs(nx) < 0.35) & (np.abs(ny) < 0.25)
    far_t = FAR_Z / dz
    fx, fy = x_cam + far_t * dx, far_t * dy
    grey = np.where(on_panel, 0.6 + 0.4 * _texture(nx, ny, 1), 0.35 * _texture(fx, fy, 2))
    depth = np.where(on_panel, near_t, far_t) * dz  # z along the optical axis
    rgb = np.repeat((255 * np.clip(grey, 0, 1)).astype(np.uint8)[..., None], 3, axis=2)
    return rgb, depth.astype(np.float32)


T0_NS = 1_300_000_000 * 10**9


def stamp_text(t: float) -> str:
    ns = T0_NS + round(t * 1e9)
    return f"{ns // 10**9}.{ns % 10**9:09d}"


def frame_index(stamp_ns: int) -> int:
    return round((stamp_ns - T0_NS) * 1e-9 / PERIOD_S)


def kinect_like_folder(
    root: Path,
    *,
    frames: int = 60,
    lag_s: float = 0.020,
    still: bool = False,
    same_stamps: bool = False,
) -> Path:
    """A TUM folder of the scene: colour and depth exposed together every frame period, the
    depth stamped ``lag_s`` after its exposure (as a Kinect's driver stamps it on arrival) and
    starting a frame before the colour; ``same_stamps`` stamps both at the exposure (one
    synchronized capture)."""
    folder = root / "rgbd_dataset_synthetic_lag"
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    rgb_lines, depth_lines = [], []
    for i in range(-1, frames):
        t = i * PERIOD_S
        rgb, depth = render(0.0 if still else t)
        if i >= 0:
            rs = stamp_text(t)
            cv2.imwrite(str(folder / "rgb" / f"{rs}.png"), rgb[:, :, ::-1])
            rgb_lines.append(f"{rs} rgb/{rs}.png")
        if i >= 0 or not same_stamps:
            ds = stamp_text(t if same_stamps else t + lag_s)
            depth_png = np.round(depth * 5000).astype(np.uint16)
            cv2.imwrite(str(folder / "depth" / f"{ds}.png"), depth_png)
            depth_lines.append(f"{ds} depth/{ds}.png")
    (folder / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (folder / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    (folder / "calibration.txt").write_text(f"{F} {F} {W / 2} {H / 2}\n")
    return folder


def exposure_of(frame: RGBDFrame, near: int) -> int:
    """Which exposure, of the frames ``near - 2 .. near + 2``, the frame's depth image shows."""
    assert frame.depth_m is not None
    candidates = range(near - 2, near + 3)
    errors = [np.nanmean(np.abs(frame.depth_m - render(k * PERIOD_S)[1])) for k in candidates]
    return candidates[int(np.argmin(errors))]


@pytest.fixture(scope="module")
def lagging(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return kinect_like_folder(tmp_path_factory.mktemp("lag"))


def test_the_depth_lag_is_measured_from_the_images(lagging: Path) -> None:
    with open_log(lagging) as log:
        sync = log.depth_sync()
    assert sync.frames >= depth_sync.MIN_FRAMES
    assert sync.source.startswith("estimated from the depth edges")
    # 20 ms lag; pairing only needs it to within half a frame period (16.7 ms) of the truth
    assert sync.offset_s == pytest.approx(0.020, abs=0.006)


def test_measured_pairing_gives_each_colour_image_its_own_depth(lagging: Path) -> None:
    """By stamps, a colour image's nearest depth image is the one exposed a frame before (13 ms
    earlier in stamp, against 20 ms later); with the measured lag it is its own."""
    checked = list(range(5, 55, 7))
    for offset, expected_shift in ((None, 0), (0.0, -1)):
        with open_log(lagging, depth_time_offset_s=offset) as log:
            frames = [e for e in log.events(imu=False) if isinstance(e, RGBDFrame)]
        by_stamp = {frame_index(f.stamp_ns): f for f in frames}
        for i in checked:
            assert exposure_of(by_stamp[i], i) == i + expected_shift, (offset, i)


def test_depth_only_frames_are_stamped_at_their_exposure(lagging: Path) -> None:
    with open_log(lagging) as log:
        offset = log.depth_sync().offset_s
        stamps = [e.stamp_ns for e in log.events(rgb=False, imu=False)]
    shift = round(offset * 1e9)
    expected = [T0_NS + round((i * PERIOD_S + 0.020) * 1e9) - shift for i in range(-1, 60)]
    assert np.array_equal(stamps, expected)


def test_a_given_offset_is_used_and_named(lagging: Path) -> None:
    with open_log(lagging, depth_time_offset_s=0.005) as log:
        assert log.depth_sync() == depth_sync.DepthSync(0.005, "given")
        stamps = [e.stamp_ns for e in log.events(rgb=False, imu=False)][:2]
    assert stamps[0] == T0_NS + round((0.020 - PERIOD_S - 0.005) * 1e9)
    for bad in (float("nan"), 1.5):
        with pytest.raises(DataError, match="depth time offset"):
            LogOptions(depth_time_offset_s=bad)


def test_synchronized_stamps_and_a_still_camera_keep_the_stamps(tmp_path: Path) -> None:
    with open_log(kinect_like_folder(tmp_path / "a", frames=20, same_stamps=True)) as log:
        sync = log.depth_sync()
    assert sync.offset_s == 0.0
    assert "coincide" in sync.source
    with open_log(kinect_like_folder(tmp_path / "b", frames=40, still=True)) as log:
        sync = log.depth_sync()
    assert sync.offset_s == 0.0
    assert sync.source.startswith("not estimated")


def test_vico_renders_are_one_synchronized_capture(tmp_path: Path) -> None:
    from vico.datasets.sim.generate import GenerateOptions, generate_log

    path = tmp_path / "r.mcap"
    generate_log(
        path, GenerateOptions(scenario="handheld", duration_s=1.0, width=160, height=120, seed=1)
    )
    with open_log(path) as log:
        assert log.depth_sync() == depth_sync.DepthSync(
            0.0, "vico's renderer (one synchronized capture)"
        )


def test_frame_subsets_keep_each_colour_image_with_its_own_depth(
    lagging: Path, tmp_path: Path
) -> None:
    out = write_frame_subset(lagging, tmp_path / "rgbd_dataset_synthetic_every2", 2)
    with open_log(out) as log:
        frames = [e for e in log.events(imu=False) if isinstance(e, RGBDFrame)]
        sync = log.depth_sync()
    assert len(frames) == 30
    # the copy keeps the stamps as recorded, and its own measurement finds the same lag
    assert sync.offset_s == pytest.approx(0.020, abs=0.006)
    for f in frames[2:-2:5]:
        i = frame_index(f.stamp_ns)
        assert exposure_of(f, i) == i


def test_edge_alignment_peaks_where_depth_and_colour_coincide() -> None:
    rgb, _ = render(0.5)
    scores = {dt: depth_sync.edge_alignment(rgb, render(0.5 + dt)[1]) for dt in (-0.033, 0, 0.033)}
    assert scores[0] > 1.1 * max(scores[-0.033], scores[0.033])
    assert np.isnan(depth_sync.edge_alignment(rgb, np.full((H, W), 2.0, np.float32)))


def test_peak_offset_interpolates_between_candidates() -> None:
    x = np.array([-0.03, 0.0, 0.03])
    # a symmetric peak at 0.01 sampled by a parabola's values
    y = 1 - (x - 0.01) ** 2 * 100
    assert depth_sync.peak_offset(x, y) == pytest.approx(0.01, abs=1e-9)
    assert depth_sync.peak_offset(x, np.array([1.0, 0.5, 0.2])) == -0.03  # no left neighbour
    # kept between the midpoints to the neighbours
    assert depth_sync.peak_offset(x, np.array([0.0, 1.0, 0.999])) <= 0.015


def test_inspect_shows_the_depth_timing_and_the_option_sets_it(
    lagging: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from vico.replay.cli import main

    def plain(text: str) -> str:  # the table's text without its borders and line wraps
        return " ".join(text.translate({ord(c): " " for c in "│┃┡━┩┏┓┗┛─"}).split())

    assert main(["inspect", "--json", str(lagging)]) == 0
    timing = json.loads(capsys.readouterr().out)["depth_timing"]
    assert timing["offset_s"] == pytest.approx(0.020, abs=0.006)
    assert timing["frames"] >= depth_sync.MIN_FRAMES
    assert main(["inspect", str(lagging)]) == 0
    text = plain(capsys.readouterr().out)
    assert "depth timing exposed" in text and "ms before its stamp" in text
    assert main(["inspect", "--depth-time-offset", "0", str(lagging)]) == 0
    text = plain(capsys.readouterr().out)
    assert "depth timing paired by the stamps as recorded (given)" in text
    assert main(["inspect", "--json", "--depth-time-offset", "auto", str(lagging)]) == 0
    assert json.loads(capsys.readouterr().out)["depth_timing"] == timing
    for bad, says in (("soon", "expected seconds or 'auto'"), ("2", "under 1 in size")):
        assert main(["inspect", "--depth-time-offset", bad, str(lagging)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and says in err and "Traceback" not in err


TUM = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "tum"
REAL_XYZ = TUM / "rgbd_dataset_freiburg1_xyz_first150"


@pytest.mark.skipif(not REAL_XYZ.is_dir(), reason=f"the real TUM RGB-D subsets are not at {TUM}")
def test_a_real_kinect_depth_lag_is_found_and_its_pairing_is_more_accurate(
    tmp_path: Path,
) -> None:
    """fr1_xyz (a Kinect v1, hand-held): by stamps each colour image gets the depth image
    exposed a frame before; the measured lag pairs it with its own, and the depth-only
    p2plane on the first 60 frames, stamped at the depth exposures, is more accurate."""
    from vico.localizers import LocalizerContext, build_localizer
    from vico.replay.pipeline import first_frame_stamp, pose_at, run_localizer
    from vico.reports import EvalOptions, evaluate

    with open_log(REAL_XYZ) as log:
        sync = log.depth_sync()
    assert 0.010 <= sync.offset_s <= 0.030, sync
    subset = write_frame_subset(REAL_XYZ, tmp_path / "rgbd_dataset_freiburg1_xyz_60", 1, 60)
    errors = {}
    for offset in (sync.offset_s, 0.0):
        with open_log(REAL_XYZ, depth_time_offset_s=offset) as log:
            gt = log.ground_truth()
            assert gt is not None
            loc = build_localizer("p2plane", {}, LocalizerContext.from_log(log))
            stamp = first_frame_stamp(log)
            assert stamp is not None
            end = stamp + 2_000_000_000  # the first 2 s
            run = run_localizer(log, loc, initial=pose_at(gt, stamp), end_ns=end)
        m = evaluate(gt, run.estimates, EvalOptions(align="se3")).to_metrics()
        errors[offset] = float(m["ape"]["trans_part"]["rmse"])
    assert errors[sync.offset_s] < 0.9 * errors[0.0], errors
    # an excerpt keeps every depth image and the stamps: it measures the lag as the whole does
    with open_log(subset) as log:
        assert log.depth_sync().offset_s == pytest.approx(sync.offset_s, abs=0.005)


def test_the_sign_test_counts_better_partners_and_unpaired_frames_against() -> None:
    x = np.array([-0.015, 0.018, 0.051])  # stamp offsets of a frame's depth candidates [s]
    good = (x, np.array([1.0, 2.0, 1.0]))  # the one 18 ms later is the colour image's own
    bad = (x, np.array([2.0, 1.0, 1.0]))
    assert depth_sync.sign_test([good] * 8, 0.020, 0.02) == (8, 8, 1 / 256)
    better, changed, p = depth_sync.sign_test([good] * 5 + [bad] * 5, 0.020, 0.02)
    assert (better, changed) == (5, 10) and p == pytest.approx(638 / 1024)
    # 80 ms leaves each frame without a depth image within the 20 ms tolerance: all against it
    assert depth_sync.sign_test([good] * 8, 0.080, 0.02)[:2] == (0, 8)
    # 45 ms gives each the depth image a frame after its own, scored no better
    assert depth_sync.sign_test([good] * 8, 0.045, 0.02)[:2] == (0, 8)
    # an offset that changes no partner is not tested
    assert depth_sync.sign_test([good] * 8, 0.001, 0.02) == (0, 0, 1.0)
