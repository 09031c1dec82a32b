"""The paper's two simulations (section V-A) with TA, PG and the QP, and the feed-forward study.

Ideal localization, ``h = 0.05 m``, ``d = 0.2 m``, ``alpha_d = 5 deg``, ``K_P = diag(20, 30, 30)``,
``k_rp = 20`` (PG: ``k_g = 1e4``), no feed-forward, Ts = 5 ms, the robot starting on the first
task (``e_P(0) = 0``, ``e_rp(0) = 0``):

1. the camera centre traces a circle of radius 0.15 m in 20 s in the vertical plane
   x = -0.8 m about (y, z) = (0, 0.6) m, looking along +x (``z_d = (-1, 0, 0)``);
2. the camera centre stays at (-0.8, 0, 0.6) m while its heading swings +-20 deg about the
   vertical with a period of 10 s (20 s simulated).

The paper reports for (1) ``max |e_rp| = 5.4e-4`` and ``max ||e_P|| = 2e-3 m``. Then the
feed-forward of section IV-A: the exact camera velocity at the control rate, and a 30 Hz pose
stream with velocity estimates (as the EKF localizers give) held to the 200 Hz loop.

Then the experiment of section V-B: the cautious gains ``K_P = 1.5 I``, ``k_rp = 1.5`` with TA on
the ``handheld`` scenario (640x480, 40 s, cached in ``benchmarks/out/logs``) localized by
``marker-ekf``, without feed-forward (as in the paper, which reports ``max e_rp ~ 0.04`` and
``max ||e_P|| ~ 0.14 m``), driven by the ground truth for comparison, and with the filter's
velocity as feed-forward.

    .venv/bin/python benchmarks/paper_simulations.py [--no-experiment]
"""

from __future__ import annotations

import math
import sys

import numpy as np

from vico.control.config import ControlConfig
from vico.control.robot import KukaLWR4
from vico.control.simulate import TrackingResult, simulate
from vico.datasets.paths import PaperCircle, PaperYaw
from vico.datasets.types import PoseEstimate

PAPER_SIM1 = {"e_P_max": 2e-3, "e_rp_max": 5.4e-4}


def line(label: str, result: TrackingResult) -> str:
    s = result.summary()
    return (
        f"  {label:<28s} max|e_P| {s['e_P_max']:.2e} m  rms {s['e_P_rms']:.2e} m  "
        f"max|e_rp| {s['e_rp_max']:.2e}  max angle {s['alpha_max_deg']:.3f} deg  "
        f"peak speed {s['q_dot_peak_ratio']:.2f} of limit"
    )


def localizer_stream(path: PaperCircle | PaperYaw, rate_hz: float) -> list[PoseEstimate]:
    """Exact poses and velocities sampled at ``rate_hz``, as an ideal localizer would give."""
    n = math.floor(path.duration_s * rate_hz + 1e-9) + 1
    t = np.arange(n) / rate_hz
    s = path.sample(t)
    poses = s.poses()
    return [
        PoseEstimate(round(t[i] * 1e9), poses[i], velocity=(s.velocity[i], s.omega[i]))
        for i in range(n)
    ]


def main() -> None:
    robot = KukaLWR4()
    config = ControlConfig()
    circle = PaperCircle(x0=-0.8, centre_z=0.6, radius=0.15, period_s=20.0, duration=20.0)
    yaw = PaperYaw(position=(-0.8, 0.0, 0.6), amplitude_deg=20.0, period_s=10.0, duration=20.0)
    print("simulation 1: circle r = 0.15 m, period 20 s, plane x = -0.8 m, centre z = 0.6 m")
    print(
        f"  {'paper (TA)':<28s} max|e_P| {PAPER_SIM1['e_P_max']:.2e} m  "
        f"max|e_rp| {PAPER_SIM1['e_rp_max']:.2e}"
    )
    for law in ("ta", "pg", "qp"):
        print(line(f"vico {law}", simulate(circle, law, config, robot=robot)))
    print("simulation 2: centre (-0.8, 0, 0.6) m, heading +-20 deg, period 10 s, 20 s")
    for law in ("ta", "pg", "qp"):
        print(line(f"vico {law}", simulate(yaw, law, config, robot=robot)))

    print("feed-forward (TA): exact camera velocity, and a 30 Hz stream with velocities held")
    with_ff = ControlConfig(feed_forward=True)
    for name, path in (("circle", circle), ("yaw", yaw)):
        base = simulate(path, "ta", config, robot=robot)
        ideal = simulate(path, "ta", with_ff, robot=robot)
        stream = localizer_stream(path, 30.0)
        held = simulate(stream, "ta", config, robot=robot)
        held_ff = simulate(stream, "ta", with_ff, robot=robot)
        print(line(f"{name} 200 Hz, no ff", base))
        print(line(f"{name} 200 Hz, exact ff", ideal))
        print(line(f"{name} 30 Hz held, no ff", held))
        print(line(f"{name} 30 Hz held, ff", held_ff))
        reduction = held.summary()["e_P_rms"] / held_ff.summary()["e_P_rms"]
        print(
            f"  {name}: feed-forward divides the rms position error of the 30 Hz stream by {reduction:.1f}"
        )
    if "--no-experiment" not in sys.argv:
        experiment()


def experiment() -> None:
    """Section V-B: cautious gains on the handheld scenario with marker-ekf poses."""
    from localizer_table import ensure_log

    from vico.control.config import control_config, gains_from
    from vico.datasets.logs import open_log
    from vico.localizers import LocalizerContext, build_localizer
    from vico.replay.pipeline import run_localizer

    path = ensure_log("handheld")
    with open_log(path) as log:
        localizer = build_localizer("marker-ekf", {}, LocalizerContext.from_log(log))
        run = run_localizer(log, localizer, ground_truth=True)
        truth = run.ground_truth
    gains = gains_from({"K_P": 1.5, "k_rp": 1.5})
    print(
        "experiment (section V-B): handheld, 640x480, 40 s, TA with K_P = 1.5 I, k_rp = 1.5; paper: max||e_P|| ~ 0.14 m, max e_rp ~ 0.04"
    )
    print(
        line(
            "marker-ekf poses, no ff",
            simulate(run.estimates, "ta", control_config({}, gains), strict_start=False),
        )
    )
    if truth is not None:
        print(
            line(
                "ground-truth poses, no ff",
                simulate(truth, "ta", control_config({}, gains), strict_start=False),
            )
        )
    print(
        line(
            "marker-ekf poses, EKF velocity ff",
            simulate(
                run.estimates,
                "ta",
                control_config({"feed_forward": True}, gains),
                strict_start=False,
            ),
        )
    )


if __name__ == "__main__":
    main()
