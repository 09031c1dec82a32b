"""StreamingSimulation: the closed loop run ahead on prefixes of a pose stream gives what
simulate gives on the whole stream, bit for bit, whatever the cuts."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest

from vico.control.config import ControlConfig
from vico.control.robot import KukaLWR4
from vico.control.simulate import StreamingSimulation, TrackingResult, simulate
from vico.datasets.geometry import so3_exp
from vico.datasets.sim.paths import PaperCircle
from vico.datasets.types import PoseEstimate, Status, Trajectory


def pose(p: np.ndarray, phi: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = so3_exp(phi)
    T[:3, 3] = p
    return T


FIELDS = ("t", "stamps_ns", "q", "q_dot", "x_d", "z_d", "x", "e_P", "e_rp", "alpha", "state",
          "at_joint_limit", "speed_ratio", "speed_demand_ratio", "sigma_min")  # fmt: skip


def assert_same(a: TrackingResult, b: TrackingResult) -> None:
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for name in ("e_P_true", "e_rp_true"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=name)
    assert a.law == b.law and a.qp_failures == b.qp_failures


def noisy_estimates(seconds: float, rate_hz: float = 30.0, seed: int = 3) -> list[PoseEstimate]:
    """A hand-held-like stream: the paper's circle at 30 Hz with pose noise, velocities, a
    LOST stretch and a frame that arrives late."""
    rng = np.random.default_rng(seed)
    path = PaperCircle(duration=seconds)
    n = math.floor(seconds * rate_hz) + 1
    t = np.arange(n) / rate_hz
    s = path.sample(t)
    out = []
    for i in range(n):
        T = s.poses()[i] @ pose(rng.normal(0, 2e-3, 3), rng.normal(0, 5e-3, 3))
        stamp = round(t[i] * 1e9)
        if 20 <= i < 26:
            out.append(PoseEstimate.lost(stamp))
        else:
            out.append(PoseEstimate(stamp, T, velocity=(s.velocity[i], s.omega[i])))
    return out


def streamed(
    law: str,
    config: ControlConfig,
    robot: KukaLWR4,
    source: Sequence[PoseEstimate] | Trajectory,
    cuts: Sequence[int],
    latency: np.ndarray | float = 0.0,
    truth: Trajectory | None = None,
    T_world_base: np.ndarray | None = None,
) -> tuple[TrackingResult, StreamingSimulation]:
    run = StreamingSimulation(
        law, config, robot=robot, strict_start=False, T_world_base=T_world_base
    )
    for n in cuts:
        prefix = (
            source[:n]
            if not isinstance(source, Trajectory)
            else source.between(int(source.stamps_ns[0]), int(source.stamps_ns[n - 1]))
        )
        lag = latency[:n] if isinstance(latency, np.ndarray) else latency
        run.advance(prefix, lag)
    return run.finish(source, truth=truth, latency=latency), run


@pytest.mark.parametrize("law", ["ta", "pg", "qp"])
@pytest.mark.parametrize(
    "config",
    [
        ControlConfig(),
        ControlConfig(feed_forward=True),
        ControlConfig(reference="interpolate"),
        ControlConfig(predict=True, feed_forward=True),
    ],
    ids=["hold", "feed-forward", "interpolate", "predict"],
)
def test_streamed_run_equals_the_batch_run(
    robot: KukaLWR4, law: str, config: ControlConfig
) -> None:
    stream = noisy_estimates(2.0)
    truth = Trajectory.from_estimates([e for e in stream if e.status is not Status.LOST])
    base = pose(np.array([0.1, -0.05, 0.0]), np.array([0.0, 0.0, 0.3]))
    batch = simulate(
        stream, law, config, robot=robot, strict_start=False, truth=truth, T_world_base=base
    )
    result, run = streamed(
        law, config, robot, stream, [1, 5, 15, 22, 40, 41, 59], truth=truth, T_world_base=base
    )
    assert_same(result, batch)
    assert run.restarts == 0


def test_steps_are_taken_ahead_only_where_later_poses_cannot_change_them(robot: KukaLWR4) -> None:
    stream = noisy_estimates(2.0)
    run = StreamingSimulation("ta", ControlConfig(), robot=robot, strict_start=False)
    assert run.advance(stream[:0]) == 0 and run.advance([PoseEstimate.lost(0)]) == 0
    settled = run.advance(stream[:20])
    # up to the last usable pose's stamp (pose 19 at 19/30 s), none past it
    assert settled == math.ceil((19 / 30) / 0.005 - 1e-6) == 127
    # the LOST poses 20-25 hold pose 19 until 25/30 s, but pose 26 may come at 26/30 s: the
    # steps after 19/30 s are not settled until a usable pose comes
    assert run.advance(stream[:26]) == settled
    assert run.advance(stream[:30]) == math.ceil((29 / 30) / 0.005 - 1e-6) == 194
    result = run.finish(stream)
    assert_same(result, simulate(stream, "ta", ControlConfig(), robot=robot, strict_start=False))
    assert run.restarts == 0 and run.steps_ahead == 0  # finish hands the loop over


def test_measured_latencies_stream_as_well(robot: KukaLWR4) -> None:
    stream = noisy_estimates(1.5)
    lag = np.random.default_rng(1).uniform(0.002, 0.06, len(stream))
    config = ControlConfig(predict=True)
    batch = simulate(stream, "ta", config, robot=robot, strict_start=False, latency=lag)
    result, run = streamed("ta", config, robot, stream, [10, 11, 30], latency=lag)
    assert_same(result, batch)
    assert run.restarts == 0


def test_ground_truth_trajectory_streams(robot: KukaLWR4) -> None:
    stream = noisy_estimates(2.0, rate_hz=100.0)
    truth = Trajectory.from_estimates([e for e in stream if e.status is not Status.LOST])
    batch = simulate(truth, "ta", ControlConfig(), robot=robot, strict_start=False, truth=truth)
    result, run = streamed("ta", ControlConfig(), robot, truth, [2, 50, 120], truth=truth)
    assert_same(result, batch)
    assert run.restarts == 0


def test_a_prefix_whose_steps_change_later_is_run_again(robot: KukaLWR4) -> None:
    # holding before the first feasible pose tracks the first feasible task: a prefix of
    # infeasible poses plans its own start, which the whole stream replaces
    stream = noisy_estimates(1.0)
    away = pose(np.array([-2.5, 2.0, 0.6]), np.zeros(3))
    changed = [PoseEstimate(e.stamp_ns, away) if i < 5 else e for i, e in enumerate(stream)]
    batch = simulate(changed, "ta", robot=robot, strict_start=False)
    run = StreamingSimulation("ta", robot=robot, strict_start=False)
    run.advance(stream[:12])  # the steps of another stream's start
    assert run.steps_ahead > 0
    assert_same(run.finish(changed), batch)
    assert run.restarts == 1


def test_finish_raises_what_simulate_raises(robot: KukaLWR4) -> None:
    from vico.datasets.errors import ControlError

    run = StreamingSimulation("ta", robot=robot, strict_start=False)
    with pytest.raises(ControlError, match="no usable pose"):
        run.finish([PoseEstimate.lost(0), PoseEstimate.lost(10)])
