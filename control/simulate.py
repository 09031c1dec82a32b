"""Closed-loop kinematic simulation of the visual coordination controller at ``Ts = 5 ms``.

A camera pose stream (a :class:`~vico.datasets.types.Trajectory`, a sequence of
:class:`~vico.datasets.types.PoseEstimate` at any rate, or a closed-form
:class:`~vico.datasets.sim.paths.CameraPath`) is held or interpolated to the control rate, passed
through the task limits, and tracked by one law from an initial configuration that solves the
first task exactly. The result is a :class:`TrackingResult` with per-step arrays.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vico.datasets.errors import ControlError, DataError
from vico.datasets.geometry import (
    quat_conjugate,
    quat_multiply,
    quat_slerp,
    quat_to_rotmat,
    quat_to_rotvec,
    rotmat_to_quat,
)
from vico.datasets.sim.paths import CameraPath, PaperCircle, PaperYaw
from vico.datasets.types import PoseEstimate, Status, Trajectory

from .config import ControlConfig
from .laws import Controller, StepResult, dls_factors, eigen_factors
from .limits import (
    STATE_CODES,
    STATES,
    Reference,
    TaskLimitSphere,
    TaskState,
)
from .robot import Kinematics, KukaLWR4

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "CAMERA_PATHS",
    "PoseStream",
    "StreamingSimulation",
    "TrackingResult",
    "camera_path",
    "control_references",
    "initial_configuration",
    "pose_stream",
    "seed_configuration",
    "simulate",
]

F64 = NDArray[np.float64]

PoseSource = Trajectory | Sequence[PoseEstimate] | CameraPath

#: The paper's simulated camera motions (section V-A) by name, with the parameters vico uses:
#: a circle of radius 0.15 m in 20 s in the plane x = -0.8 m about (y, z) = (0, 0.6) m, looking
#: along +x; and the camera fixed at (-0.8, 0, 0.6) m, its heading swinging +-20 deg in 10 s.
#: ``vico control --scenario NAME`` drives the controller on them; they are the camera paths of
#: the synthetic-log scenarios of the same names (:data:`vico.datasets.sim.scenarios.SCENARIOS`).
CAMERA_PATHS: dict[str, type[PaperCircle] | type[PaperYaw]] = {
    "paper-circle": PaperCircle,
    "paper-yaw": PaperYaw,
}


def camera_path(name: str, duration_s: float | None = None) -> CameraPath:
    """The camera path ``name`` (:data:`CAMERA_PATHS`), lasting ``duration_s`` [s] (default
    20 s)."""
    try:
        cls = CAMERA_PATHS[name]
    except KeyError:
        msg = f"unknown camera path {name!r}; valid camera paths: {', '.join(CAMERA_PATHS)}"
        raise ControlError(msg) from None
    if duration_s is None:
        return cls()
    if not (math.isfinite(duration_s) and duration_s > 0):
        msg = f"camera path duration must be positive [s], got {duration_s}"
        raise ControlError(msg)
    return cls(duration=float(duration_s))


@dataclass(frozen=True, eq=False)
class PoseStream:
    """Camera poses ``T_world_cam`` ``(N, 4, 4)`` at ``stamps_ns`` (strictly increasing), with
    the camera's world-frame velocities ``v`` [m/s] and ``omega`` [rad/s] ``(N, 3)`` where
    ``has_velocity`` is true (NaN elsewhere)."""

    stamps_ns: NDArray[np.int64]
    T_world_cam: F64
    v: F64
    omega: F64
    has_velocity: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])


def _check_poses(T: F64, what: str) -> None:
    if not np.isfinite(T).all():
        i = int(np.flatnonzero(~np.isfinite(T).reshape(len(T), -1).all(axis=1))[0])
        msg = f"{what}: NaN or infinite pose at index {i}"
        raise ControlError(msg)
    R = T[:, :3, :3]
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    if (err > 1e-6).any():
        msg = f"{what}: pose {int(np.argmax(err))} has no rotation matrix (|R^T R - I| = {err.max():.2g})"
        raise ControlError(msg)


def pose_stream(
    poses: Trajectory | Sequence[PoseEstimate], what: str = "pose stream"
) -> PoseStream:
    """The usable camera poses of a trajectory or of localizer estimates (``LOST`` skipped).

    An estimate's ``velocity`` ``(v, omega)`` is kept for feed-forward; a trajectory has none.
    """
    if isinstance(poses, Trajectory):
        if len(poses) == 0:
            msg = f"{what}: no poses"
            raise ControlError(msg)
        n = len(poses)
        T = poses.poses()
        nan = np.full((n, 3), np.nan)
        stream = PoseStream(poses.stamps_ns.copy(), T, nan, nan.copy(), np.zeros(n, dtype=bool))
    else:
        chosen = [e for e in poses if e.status is not Status.LOST]
        if not chosen:
            msg = f"{what}: no usable pose (every estimate is LOST or there are none)"
            raise ControlError(msg)
        stamps = np.array([e.stamp_ns for e in chosen], dtype=np.int64)
        if (np.diff(stamps) <= 0).any():
            i = int(np.flatnonzero(np.diff(stamps) <= 0)[0]) + 1
            msg = f"{what}: stamps are not strictly increasing at estimate {i}"
            raise ControlError(msg)
        T = np.stack([np.asarray(e.T_world_cam, dtype=np.float64) for e in chosen])
        v, w, has = _velocities(chosen)
        stream = PoseStream(stamps, T, v, w, has)
    _check_poses(stream.T_world_cam, what)
    return stream


def _velocities(chosen: Sequence[PoseEstimate]) -> tuple[F64, F64, NDArray[np.bool_]]:
    """The estimates' ``velocity`` ``(v, omega)`` as ``(N, 3)`` arrays (NaN where there is
    none) and whether each is there and finite."""
    n = len(chosen)
    v = np.full((n, 3), np.nan)
    w = np.full((n, 3), np.nan)
    given = [i for i, e in enumerate(chosen) if e.velocity is not None]
    if given:
        pairs = [chosen[i].velocity for i in given]
        try:  # one array each: velocities as localizers make them, (3,) arrays
            vs = np.array([p[0] for p in pairs], dtype=np.float64)  # type: ignore[index]
            ws = np.array([p[1] for p in pairs], dtype=np.float64)  # type: ignore[index]
        except ValueError:
            vs = ws = np.zeros(0)
        if vs.shape != (len(given), 3) or ws.shape != (len(given), 3):
            vs = np.array([np.asarray(p[0], dtype=np.float64).reshape(3) for p in pairs])  # type: ignore[index]
            ws = np.array([np.asarray(p[1], dtype=np.float64).reshape(3) for p in pairs])  # type: ignore[index]
        v[given] = vs
        w[given] = ws
    has = np.isfinite(v).all(axis=1) & np.isfinite(w).all(axis=1)
    return v, w, has


def _quaternions(R: F64, what: str) -> F64:
    """Unit quaternions ``(N, 4)`` of rotation matrices ``(N, 3, 3)`` as scipy's
    ``Rotation.from_matrix`` makes them: matrices whose ``R R^T`` is not the identity to
    ``1e-12`` are first replaced by the nearest rotation (``U V^T`` of their SVD)."""
    G = R @ np.swapaxes(R, -1, -2)
    off = ~np.isclose(G, np.eye(3), rtol=1e-5, atol=1e-12).all(axis=(1, 2))
    if off.any():
        R = R.copy()
        U, _, Vt = np.linalg.svd(R[off])
        R[off] = U @ Vt
    if (np.linalg.det(R) <= 0.0).any():
        i = int(np.flatnonzero(np.linalg.det(R) <= 0.0)[0])
        msg = f"{what}: pose {i} is a reflection, not a rotation"
        raise ControlError(msg)
    return rotmat_to_quat(R)


def _rotvec_matrices(phi: F64) -> F64:
    """Rotation matrices ``(N, 3, 3)`` of rotation vectors ``(N, 3)`` [rad], through the
    quaternion ``(sin(a / 2) phi / a, cos(a / 2))`` as scipy's ``Rotation.from_rotvec`` (its
    series below 1e-3 rad)."""
    angle = np.sqrt(np.einsum("ij,ij->i", phi, phi))
    a2 = angle * angle
    small = angle <= 1e-3
    scale = np.where(
        small, 0.5 - a2 / 48.0 + a2 * a2 / 3840.0, np.sin(0.5 * angle) / np.where(small, 1.0, angle)
    )
    quat = np.empty((len(phi), 4))
    quat[:, :3] = scale[:, None] * phi
    quat[:, 3] = np.cos(0.5 * angle)
    return quat_to_rotmat(quat)


def _control_times(length: float, ts: float) -> F64:
    """The control instants ``k Ts`` [s] from 0 to ``length`` [s]."""
    return np.arange(math.floor(length / ts + 1e-9) + 1, dtype=np.float64) * ts


def _interpolated(
    stream: PoseStream, rel: F64, t: F64, what: str
) -> tuple[NDArray[np.intp], NDArray[np.intp], F64, F64, F64]:
    """The stream interpolated at the times ``t`` [s] (its stamps are ``rel`` [s] on the same
    clock): the bracketing indices ``i``, ``j``, the fraction ``s`` in ``[0, 1]`` (clipped:
    before the first pose it is the first, after the last the last), positions ``(K, 3)``
    linearly and rotations ``(K, 3, 3)`` along the shorter arc, ``R_i exp(s log(R_i^T R_j))``.
    A stream of one pose gives that pose."""
    T_src = stream.T_world_cam
    p_src = T_src[:, :3, 3]
    R_src = T_src[:, :3, :3]
    i = np.clip(np.searchsorted(rel, t + 1e-12, side="right") - 1, 0, len(rel) - 1)
    if len(rel) == 1:
        return i, i, np.zeros_like(t), p_src[i].copy(), R_src[i].copy()
    j = np.minimum(i + 1, len(rel) - 1)
    span = rel[j] - rel[i]
    s = np.divide(t - rel[i], span, out=np.zeros_like(t), where=span > 0)
    s = np.clip(s, 0.0, 1.0)
    quats = _quaternions(R_src, what)
    R = quat_to_rotmat(quat_slerp(quats[i], quats[j], s))
    p = p_src[i] + s[:, None] * (p_src[j] - p_src[i])
    return i, j, s, p, R


def _rotation_rates(q_from: F64, q_to: F64, dt: F64) -> F64:
    """World-frame angular velocities ``(N, 3)`` [rad/s] turning the rotations of unit
    quaternions ``q_from`` into those of ``q_to`` ``(N, 4)`` in ``dt`` [s]: ``log(R_to
    R_from^T) / dt`` (the shorter arc)."""
    turn = quat_multiply(q_to, quat_conjugate(q_from))
    return np.asarray(quat_to_rotvec(turn) / dt[:, None], dtype=np.float64)


def _arrivals(arrival: F64, t: F64) -> tuple[NDArray[np.bool_], NDArray[np.intp], NDArray[np.intp]]:
    """For each control time ``t`` [s]: whether any pose has arrived (``arrival <= t``, on
    the same clock), the index of the newest arrived pose (latest stamp; 0 before the first
    arrival) and of the second newest (-1 if none)."""
    order = np.argsort(arrival, kind="stable")
    newest = np.empty(len(order), dtype=np.intp)
    second = np.empty(len(order), dtype=np.intp)
    best, runner_up = -1, -1
    for c, k in enumerate(order.tolist()):  # poses in their order of arrival
        if k > best:
            best, runner_up = k, best
        elif k > runner_up:
            runner_up = k
        newest[c], second[c] = best, runner_up
    count = np.searchsorted(arrival[order], t + 1e-12, side="right")
    arrived = count > 0
    last = np.maximum(count - 1, 0)
    return arrived, np.where(arrived, newest[last], 0), np.where(arrived, second[last], -1)


def _extrapolated(p: F64, R: F64, v: F64, w: F64, dt: F64) -> tuple[F64, F64]:
    """Positions ``p + dt v`` and rotations ``exp(w dt) R`` (world-frame ``v`` [m/s], ``w``
    [rad/s], ``dt`` [s] per row)."""
    return p + dt[:, None] * v, _rotvec_matrices(w * dt[:, None]) @ R


def _held_with_latency(
    stream: PoseStream, rel: F64, t: F64, latency: F64, config: ControlConfig
) -> tuple[F64, F64, F64 | None, F64 | None]:
    """Hold mode with the poses arriving ``latency`` [s] (one per pose) after their stamps:
    positions, rotations and (with feed-forward) rates at the control times ``t`` [s].

    At each instant the pose held is the newest ARRIVED one (an older pose arriving after a
    newer one is ignored); before the first arrival, the first pose (the robot starts on its
    task) with zero rates. Without ``predict`` it is held as today (with feed-forward:
    extrapolated by its own velocity for at most ``max_extrapolation_s`` from its stamp). With
    ``predict`` it is extrapolated from its stamp to the instant by its own velocity, else by
    the finite difference of the two newest arrived poses, for at most its latency +
    ``max_extrapolation_s`` (the known delay, then at most that long waiting for the next
    pose); feed-forward then feeds that velocity until the cap, zero after.
    """
    arrived, i, j = _arrivals(rel + latency, t)
    age = np.where(arrived, t - rel[i], 0.0)
    T_src = stream.T_world_cam
    p = T_src[i, :3, 3]
    R = T_src[i, :3, :3]
    zero = np.zeros((len(t), 3))
    if config.predict:
        own = arrived & stream.has_velocity[i]
        fd = arrived & ~own & (j >= 0)
        v = zero.copy()
        w = zero.copy()
        v[own] = stream.v[i[own]]
        w[own] = stream.omega[i[own]]
        if fd.any():
            a, b = i[fd], j[fd]
            dt_pair = rel[a] - rel[b]
            v[fd] = (T_src[a, :3, 3] - T_src[b, :3, 3]) / dt_pair[:, None]
            quats = _quaternions(T_src[:, :3, :3], "pose stream")
            w[fd] = _rotation_rates(quats[b], quats[a], dt_pair)
        ok = own | fd
        cap = latency[i] + config.max_extrapolation_s
        p, R = _extrapolated(p, R, v, w, np.where(ok, np.minimum(age, cap), 0.0))
        if not config.feed_forward:
            return p, R, None, None
        fresh = (ok & (age <= cap))[:, None]
        return p, R, np.where(fresh, v, 0.0), np.where(fresh, w, 0.0)
    if not (config.feed_forward and bool(stream.has_velocity.any())):
        return p.copy(), R.copy(), None, None
    ok = arrived & stream.has_velocity[i]
    fresh = ok & (age <= config.max_extrapolation_s)
    v_i = np.where(ok[:, None], stream.v[i], 0.0)
    w_i = np.where(ok[:, None], stream.omega[i], 0.0)
    p, R = _extrapolated(
        p, R, v_i, w_i, np.where(ok, np.minimum(age, config.max_extrapolation_s), 0.0)
    )
    return p, R, np.where(fresh[:, None], v_i, 0.0), np.where(fresh[:, None], w_i, 0.0)


def _to_base(stream: PoseStream, T_base_world: F64 | None) -> PoseStream:
    """The stream in the robot's base frame: ``T_base_world @ T_world_cam``, the velocities
    rotated by ``R_base_world`` (unchanged when ``T_base_world`` is ``None``)."""
    if T_base_world is None:
        return stream
    R = T_base_world[:3, :3]
    return PoseStream(
        stream.stamps_ns,
        np.matmul(T_base_world, stream.T_world_cam),
        stream.v @ R.T,
        stream.omega @ R.T,
        stream.has_velocity,
    )


def _poses(p: F64, R: F64) -> F64:
    T = np.zeros((len(p), 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = p
    T[:, 3, 3] = 1.0
    return T


def _camera_at_control_times(
    source: PoseSource,
    config: ControlConfig,
    duration_s: float | None,
    latency: F64 | float | None = None,
    T_base_world: F64 | None = None,
) -> tuple[int, F64, F64, F64 | None, F64 | None]:
    """Start stamp [ns], control times [s] from it, camera poses ``(K, 4, 4)`` and velocities
    ``(K, 3)`` (or ``None`` without feed-forward) at the control rate, in the base frame when
    ``T_base_world`` is given (else the source's). ``latency`` [s]: ``None`` for none, a
    number for a :class:`CameraPath`, one per usable pose of a stream (see
    :func:`_held_with_latency`)."""
    ts = config.ts
    if isinstance(source, CameraPath):
        length = source.duration_s if duration_s is None else min(duration_s, source.duration_s)
        t: F64 = _control_times(length, ts)
        if latency is None and not config.predict:
            sample = source.sample(t)
            T = sample.poses()
            v_path, w_path = sample.velocity, sample.omega
        else:
            # the pose with stamp s arrives at s + L: the newest arrived is the path at t - L,
            # before the first arrival its start; extrapolated and fed forward as a stream's
            lag = 0.0 if latency is None else float(latency)
            before = t < lag - 1e-12
            tau = np.where(before, 0.0, t - lag)
            sample = source.sample(tau)
            age = np.where(before, 0.0, t - tau)
            p, R = sample.position, sample.R_world_cam
            v_path = np.where(before[:, None], 0.0, sample.velocity)
            w_path = np.where(before[:, None], 0.0, sample.omega)
            cap = lag + config.max_extrapolation_s if config.predict else config.max_extrapolation_s
            if config.predict or config.feed_forward:
                p, R = _extrapolated(p, R, v_path, w_path, np.minimum(age, cap))
            fresh = (~before & (age <= cap))[:, None]
            v_path, w_path = np.where(fresh, v_path, 0.0), np.where(fresh, w_path, 0.0)
            T = _poses(p, R)
        if T_base_world is not None:
            T = np.matmul(T_base_world, T)
            v_path = v_path @ T_base_world[:3, :3].T
            w_path = w_path @ T_base_world[:3, :3].T
        if config.feed_forward:
            return 0, t, T, v_path, w_path
        return 0, t, T, None, None

    stream = _to_base(pose_stream(source), T_base_world)
    start = int(stream.stamps_ns[0])
    rel = (stream.stamps_ns - start).astype(np.float64) * 1e-9
    end = float(rel[-1])
    if not isinstance(source, Trajectory):
        # LOST estimates after the last usable one keep the run going: the controller holds
        # that pose until the last estimate's stamp, as a robot whose localizer lost track would
        end = max(end, (max(int(e.stamp_ns) for e in source) - start) * 1e-9)
    length = end if duration_s is None else min(duration_s, end)
    t = _control_times(length, ts)
    if latency is not None or config.predict:
        lags = np.zeros(len(rel)) if latency is None else np.asarray(latency, dtype=np.float64)
        p_held, R_held, v_held, w_held = _held_with_latency(stream, rel, t, lags, config)
        return start, t, _poses(p_held, R_held), v_held, w_held
    i = np.clip(np.searchsorted(rel, t + 1e-12, side="right") - 1, 0, len(rel) - 1)
    T_src = stream.T_world_cam
    p_src = T_src[:, :3, 3]
    R_src = T_src[:, :3, :3]
    use_ff = config.feed_forward and bool(stream.has_velocity.any())
    v: F64 | None = None
    w: F64 | None = None
    if config.reference == "interpolate" and len(rel) > 1:
        i, j, s, p, R = _interpolated(stream, rel, t, "pose stream")
        if use_ff:
            ok = stream.has_velocity[i] & stream.has_velocity[j]
            v = np.where(
                ok[:, None], (1 - s[:, None]) * stream.v[i] + s[:, None] * stream.v[j], 0.0
            )
            w = np.where(
                ok[:, None], (1 - s[:, None]) * stream.omega[i] + s[:, None] * stream.omega[j], 0.0
            )
    else:
        # hold the latest pose; with feed-forward, extrapolate it by its velocity for at most
        # max_extrapolation_s, after which the pose freezes and the rates are zero
        age = t - rel[i]
        p = p_src[i].copy()
        R = R_src[i].copy()
        if use_ff:
            ok = stream.has_velocity[i]
            fresh = ok & (age <= config.max_extrapolation_s)
            dt = np.where(ok, np.minimum(age, config.max_extrapolation_s), 0.0)
            v_i = np.where(ok[:, None], stream.v[i], 0.0)
            w_i = np.where(ok[:, None], stream.omega[i], 0.0)
            p = p + dt[:, None] * v_i
            R = _rotvec_matrices(w_i * dt[:, None]) @ R
            v = np.where(fresh[:, None], v_i, 0.0)
            w = np.where(fresh[:, None], w_i, 0.0)
    return start, t, _poses(p, R), v, w


def control_references(
    T_world_cam: F64,
    sphere: TaskLimitSphere,
    config: ControlConfig,
    v: F64 | None = None,
    omega: F64 | None = None,
) -> tuple[F64, F64, F64, F64, NDArray[np.int8]]:
    """References for camera poses at the control rate, task limits applied: while ``holding``
    the last usable ``x_d``, ``z_d`` are kept with zero rates; holding before any usable pose
    keeps the first usable one (the robot starts there). Returns ``x_d``, ``z_d``,
    ``x_d_dot``, ``z_d_dot`` ``(K, 3)`` and state codes ``(K,)``."""
    x_d, z_d, x_d_dot, z_d_dot, codes = sphere.resolve_many(
        T_world_cam, config.h, config.d, v, omega
    )
    holding = codes == STATE_CODES[TaskState.HOLDING]
    if holding.all():
        msg = "no camera pose of the stream gives a feasible task (every pose is beyond the task-limit sphere)"
        raise ControlError(msg)
    if holding.any():
        idx = np.where(~holding, np.arange(len(codes)), -1)
        idx = np.maximum.accumulate(idx)
        first = int(np.flatnonzero(~holding)[0])
        idx[idx < 0] = first
        x_d = x_d[idx]
        z_d = z_d[idx]
        x_d_dot[holding] = 0.0
        z_d_dot[holding] = 0.0
    return x_d, z_d, x_d_dot, z_d_dot, codes


def seed_configuration(
    robot: KukaLWR4, x_d: ArrayLike, z_d: ArrayLike, alpha_d: float = math.radians(5.0)
) -> F64:
    """A non-singular configuration [rad] that nearly solves the task ``(x_d, z_d)``.

    Planar geometry in the vertical plane through the shoulder and the wrist point
    ``w = x_d - (wrist_to_flange + tool_offset) z_d`` with the robot's
    :attr:`~vico.control.robot.KukaLWR4.upper_arm` and ``forearm`` as the two links (0.40 m,
    0.39 m and 0.078 m for the shipped URDF): joint 1 turns that plane (joint 2, about -y,
    leans the arm towards -x of it), joints 2 and 4 place the wrist with the elbow up, joint 6
    pitches the approach axis to ``alpha_d`` off the direction of ``z_d`` in that plane; joints
    3 and 5 are slightly turned so that no axes line up.
    """
    x_d = np.asarray(x_d, dtype=np.float64).reshape(3)
    z_d = np.asarray(z_d, dtype=np.float64).reshape(3)
    upper_arm, forearm = robot.upper_arm, robot.forearm
    w = x_d - (robot.wrist_to_flange + robot.tool_offset) * z_d - robot.shoulder
    azimuth = math.atan2(w[1], w[0]) if math.hypot(w[0], w[1]) > 1e-6 else math.pi
    q1 = math.remainder(azimuth - math.pi, 2.0 * math.pi)
    sign = 1.0  # leaning towards -x of the turned plane
    if abs(q1) > robot.limits.upper[0] - 0.05:
        q1, sign = math.remainder(azimuth, 2.0 * math.pi), -1.0
    r = math.hypot(w[0], w[1])  # horizontal reach in the plane [m]
    height = float(w[2])
    dist = min(math.hypot(r, height), upper_arm + forearm - 1e-3)
    cos_elbow = (dist**2 - upper_arm**2 - forearm**2) / (2 * upper_arm * forearm)
    bend = math.acos(max(-1.0, min(1.0, cos_elbow)))  # elbow bend [rad]
    to_wrist = math.atan2(r, height)  # lean of the shoulder-wrist line from vertical
    inner = math.atan2(forearm * math.sin(bend), upper_arm + forearm * math.cos(bend))
    lean2 = to_wrist - inner  # upper-arm lean from vertical (elbow up)
    lean4 = bend  # forearm leans further by the bend
    # approach axis: pitch of z_d in the plane, measured the same way, then alpha_d off it
    horizontal = z_d[0] * math.cos(azimuth) + z_d[1] * math.sin(azimuth)
    pitch = math.atan2(horizontal, float(z_d[2])) + alpha_d
    lean6 = pitch - lean2 - lean4
    q = np.array([q1, sign * lean2, 0.1, -sign * lean4, -0.4, sign * lean6, 0.0])
    return np.clip(q, robot.limits.lower + 0.05, robot.limits.upper - 0.05)


#: The solver keeps joints out of this band before their limits (a null-space step) [rad].
_BAND = math.radians(10.0)
#: Steps of the damped Gauss-Newton iteration are limited to this much per joint [rad], so that
#: it follows the task rather than jumping.
_MAX_STEP = 0.2
#: Below this residual, where the damping of a near-singular task only slows the convergence
#: down (each step takes ``lambda^2 / (sigma^2 + lambda^2)`` of the error along the damped
#: direction), the undamped Gauss-Newton step is taken if it moves no joint by more than
#: :data:`_NEWTON_STEP` [rad]; it converges quadratically to the point the damped steps approach.
_NEWTON_RESIDUAL = 1e-6
_NEWTON_STEP = 1e-3
#: ``strict=False``: a seed whose residual has not improved for this many iterations is given up
#: (the iteration wanders about a task it cannot solve) and refined by least squares instead.
_STALL_ITERATIONS = 50


class _AugmentedTask:
    """The errors ``e = (x_d - x, f_d - z_d^T z_e)`` and the Jacobian ``J_A = [J_P; J_rp]`` of
    one task, in buffers that each :meth:`residual` / :meth:`jacobian` overwrites."""

    def __init__(self, robot: KukaLWR4, x_d: F64, z_d: F64, f_d: float) -> None:
        self.robot = robot
        self.x_d = x_d
        self.z_d = z_d.tolist()
        self.f_d = f_d
        self.kin = Kinematics(robot.n)
        self.e = np.zeros(4)
        self.J = np.zeros((4, robot.n))

    def residual(self, q: F64) -> float:
        """Evaluates the kinematics and ``e`` at ``q``; returns ``max |e_i|``."""
        kin = self.robot.kinematics(q, self.kin)
        e = self.e
        np.subtract(self.x_d, kin.x, out=e[:3])
        ze0, ze1, ze2 = kin.z_e.tolist()
        zd0, zd1, zd2 = self.z_d
        e[3] = self.f_d - (zd0 * ze0 + zd1 * ze1 + zd2 * ze2)
        return max(abs(v) for v in e.tolist())

    def jacobian(self) -> F64:
        """``J_A`` (4 x n) at the configuration of the last :meth:`residual`; ``J_rp =
        (z_e x z_d)^T J_O`` (eq. 6)."""
        kin, J = self.kin, self.J
        J[:3] = kin.J_P
        ze0, ze1, ze2 = kin.z_e.tolist()
        zd0, zd1, zd2 = self.z_d
        c = np.array([ze1 * zd2 - ze2 * zd1, ze2 * zd0 - ze0 * zd2, ze0 * zd1 - ze1 * zd0])
        np.matmul(c, kin.J_O, out=J[3])
        return J


def _solve_task(
    task: _AugmentedTask,
    q: F64,
    epsilon: float,
    lambda_max: float,
    tolerance: float,
    max_iterations: int,
    stall: int | None = None,
) -> tuple[F64, float, F64, float]:
    """Damped Gauss-Newton on the augmented task from ``q`` (clipped to the joint limits): the
    DLS step of eq. (10)-(11), a null-space step keeping joints out of the last 10 deg before
    their limits, steps limited to 0.2 rad; near the solution the undamped step
    (:data:`_NEWTON_RESIDUAL`). Stops at ``residual <= tolerance``, after ``max_iterations``, or
    (``stall``) when the residual has not improved for that many iterations. Returns the last
    ``q`` and its residual, and the iterate of least residual and that residual."""
    limits = task.robot.limits
    lower, upper = limits.lower, limits.upper
    band_lo, band_hi = lower + _BAND, upper - _BAND
    bands = list(zip(band_lo.tolist(), band_hi.tolist(), strict=True))
    eps2 = epsilon * epsilon
    best_q, best = q, math.inf
    since_best = 0
    residual = math.inf
    for _ in range(max_iterations):
        residual = task.residual(q)
        if residual < best:
            best_q, best, since_best = q, residual, 0
        else:
            since_best += 1
            if stall is not None and since_best >= stall:
                break
        if residual <= tolerance:
            break
        J = task.jacobian()
        e = task.e
        M, d, U, sigma2 = dls_factors(J, epsilon, lambda_max)
        in_band = any(v < lo or v > hi for v, (lo, hi) in zip(q.tolist(), bands, strict=True))
        if in_band:
            # the gradient of H_lim = 1/2 sum(depth^2) in the band, through the null space:
            # dq = J^DLS e + (I - J^DLS J) g = J^DLS (e - J g) + g
            g = -0.5 * (np.maximum(q - band_hi, 0.0) + np.minimum(q - band_lo, 0.0))
            dq = M @ (d * ((e - J @ g) @ U)) + g
        else:
            dq = M @ (d * (e @ U))
            if residual <= _NEWTON_RESIDUAL and min(sigma2) < eps2:
                cutoff2 = 1e-30 * max(sigma2)
                plain = np.array([1.0 / s2 if s2 > cutoff2 else 0.0 for s2 in sigma2])
                newton = M @ (plain * (e @ U))
                if max(abs(v) for v in newton.tolist()) <= _NEWTON_STEP:
                    dq = newton
        norm = max(abs(v) for v in dq.tolist())
        if norm > _MAX_STEP:
            dq *= _MAX_STEP / norm
        q = np.minimum(np.maximum(q + dq, lower), upper)
    return q, residual, best_q, best


def _free_jacobian(task: _AugmentedTask, q: F64) -> F64:
    """``J_A`` at ``q`` (the last :meth:`_AugmentedTask.residual`) without the columns of the
    joints at a limit that the descent direction ``J^T e`` of ``|e|^2`` pushes further out."""
    J = task.jacobian()
    limits = task.robot.limits
    descent = (J.T @ task.e).tolist()
    for j, (v, lo, hi, g) in enumerate(
        zip(q.tolist(), limits.lower.tolist(), limits.upper.tolist(), descent, strict=True)
    ):
        if (v <= lo and g < 0.0) or (v >= hi and g > 0.0):
            J[:, j] = 0.0
    return J


def _closest_configuration(
    task: _AugmentedTask, q: F64, max_iterations: int = 50
) -> tuple[F64, float]:
    """A configuration of least ``|e|^2`` near ``q`` inside the joint limits (the task cannot be
    solved): Levenberg-Marquardt, ``dq = J^T (J J^T + mu I)^-1 e`` clipped to the limits (joints
    at a limit that the descent would push out are held), ``mu`` updated from the ratio of the
    actual to the predicted decrease (Nielsen's rule). Stops when a step decreases ``|e|^2`` by
    less than ``1e-10`` of it, after eight failed steps in a row, or after ``max_iterations``
    (the minimum of a task beyond reach takes about 20; where the minimum is near a singular
    configuration in a joint limit, the last steps creep). Returns ``q`` and its residual
    ``max |e_i|``."""
    lower, upper = task.robot.limits.lower, task.robot.limits.upper
    residual = task.residual(q)
    e = task.e.copy()
    cost = float(e @ e)
    M, U, sigma2 = eigen_factors(_free_jacobian(task, q))
    a = e @ U
    mu = 1e-3 * max(sigma2[-1], 1e-300)
    nu = 2.0
    for _ in range(max_iterations):
        weights = [1.0 / (s2 + mu) for s2 in sigma2]
        dq = M @ (a * weights)
        # predicted |e|^2 - |e - J dq|^2 = sum a_i^2 s_i^2 (s_i^2 + 2 mu) / (s_i^2 + mu)^2
        predicted = sum(
            ai * ai * s2 * (s2 + 2.0 * mu) * w * w
            for ai, s2, w in zip(a.tolist(), sigma2, weights, strict=True)
        )
        trial = np.minimum(np.maximum(q + dq, lower), upper)
        trial_residual = task.residual(trial)
        trial_cost = float(task.e @ task.e)
        decrease = cost - trial_cost
        if decrease > 0.0:
            q, residual, cost = trial, trial_residual, trial_cost
            if decrease <= 1e-10 * cost or max(abs(v) for v in dq.tolist()) <= 1e-12:
                break
            rho = decrease / predicted if predicted > 0.0 else 1.0
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            e = task.e.copy()
            M, U, sigma2 = eigen_factors(_free_jacobian(task, q))
            a = e @ U
        else:
            if nu > 2.0**8:  # eight failures in a row: |e|^2 is at a minimum to round-off
                break
            mu *= nu
            nu *= 2.0
    return q, residual


def _random_seeds(robot: KukaLWR4) -> Iterator[F64]:
    """Six seeded random configurations 20 deg inside the joint limits."""
    rng = np.random.default_rng(0)
    margin = math.radians(20.0)
    yield from rng.uniform(robot.limits.lower + margin, robot.limits.upper - margin, (6, robot.n))


def initial_configuration(
    robot: KukaLWR4,
    x_d: ArrayLike,
    z_d: ArrayLike,
    alpha_d: float,
    q_seed: ArrayLike | None = None,
    epsilon: float = 0.02,
    lambda_max: float = 0.02,
    tolerance: float = 1e-12,
    max_iterations: int = 300,
    *,
    strict: bool = True,
) -> F64:
    """A configuration [rad] with ``e_P = 0`` and ``e_rp = 0`` for the task ``(x_d, z_d)``.

    Damped Gauss-Newton on the augmented task (:func:`_solve_task`), inside the joint limits,
    from ``q_seed``; without a seed from :func:`seed_configuration` and, should that not
    converge, from variants of it (joints 3 and 5 turned, the other lean) and a few seeded
    random configurations. Raises :class:`ControlError` when none converges to ``|e_P|, |e_rp|
    <= tolerance``. With ``strict=False`` it tries only the first three seeds (a seed whose
    residual has not improved for 50 iterations is given up) and returns the configuration of
    smallest residual: each seed's best iterate refined by least squares (Levenberg-Marquardt
    on ``|e|^2``), ties within 1e-4 of the residual going to the earlier seed. The closed loop
    then starts with an error, as a real robot facing an unreachable first pose would. A task
    point farther from the shoulder than :attr:`KukaLWR4.reach` cannot be solved from any seed:
    the iteration is skipped (and the error says so).
    """
    x_d = np.asarray(x_d, dtype=np.float64).reshape(3)
    z_d = np.asarray(z_d, dtype=np.float64).reshape(3)
    f_d = math.cos(alpha_d)
    seeds: Iterable[F64]
    if q_seed is not None:
        seeds = [np.array(q_seed, dtype=np.float64).reshape(robot.n)]
        if not np.isfinite(seeds[0]).all():
            msg = f"initial configuration seed {seeds[0].tolist()} is not finite"
            raise ControlError(msg)
    else:
        base = seed_configuration(robot, x_d, z_d, alpha_d)
        variants = [base]
        for j, delta in ((4, 0.8), (4, -0.8), (2, 0.8), (2, -0.8)):
            variant = base.copy()
            variant[j] += delta
            variants.append(variant)
        if not strict:
            # a replayed first pose may be unreachable: no exhaustive search, the loop
            # converges anyway
            seeds = variants[:3]
        else:  # the random seeds are drawn only if the five above fail (numpy.random: 40 ms)
            seeds = itertools.chain(variants, _random_seeds(robot))
    task = _AugmentedTask(robot, x_d, z_d, f_d)
    distance = float(np.linalg.norm(x_d - robot.shoulder))
    beyond_reach = distance > robot.reach + 1e-9
    starts: list[tuple[F64, float]] = []
    for seed in seeds:
        q0 = np.clip(seed, robot.limits.lower, robot.limits.upper)
        if beyond_reach:
            starts.append((q0, math.inf))
            continue
        q, residual, best_q, best_residual = _solve_task(
            task,
            q0,
            epsilon,
            lambda_max,
            tolerance,
            max_iterations,
            None if strict else _STALL_ITERATIONS,
        )
        if residual <= tolerance:
            return q
        starts.append((best_q, best_residual))
    if strict:
        # what to report: the closest configuration from the start nearest to the task
        start = min(starts, key=lambda item: item[1])[0]
        best_q, best_residual = _closest_configuration(task, start)
        if q_seed is None and best_residual <= tolerance:
            # no seed was asked for, and the least-squares pass from the best start solves the
            # task exactly (the damped Gauss-Newton runs stalled at joint limits)
            return best_q
        reach = (
            f", {distance:.3f} m from the shoulder, beyond the arm's reach of {robot.reach:.3f} m"
            if beyond_reach
            else ""
        )
        msg = (
            f"cannot solve the initial task x_d = {np.round(x_d, 4).tolist()} m, "
            f"z_d = {np.round(z_d, 4).tolist()}{reach} (best residual {best_residual:.2g} at "
            f"q = {np.round(best_q, 3).tolist()}); give a seed configuration"
        )
        raise ControlError(msg)
    best_q, best_residual = starts[0][0], math.inf
    for start, _ in starts:
        q, residual = _closest_configuration(task, start)
        if residual <= tolerance:
            return q
        if residual < best_residual * (1.0 - 1e-4):
            best_q, best_residual = q, residual
    return best_q


def _identity4() -> F64:
    return np.eye(4)


@dataclass(frozen=True, eq=False)
class TrackingResult:
    """Per-step record of a closed-loop run (``K`` steps of ``ts`` seconds), world frame (the
    frame of the source; the robot's base stands at ``T_world_base`` in it).

    ``t`` [s] from the first pose, ``stamps_ns`` absolute; ``q`` [rad] and the applied command
    ``q_dot`` [rad/s] ``(K, 7)``; the reference ``x_d`` [m], ``z_d`` ``(K, 3)``; the tool position
    ``x`` [m]; the errors ``e_P = x_d - x`` [m] ``(K, 3)`` and ``e_rp`` ``(K,)`` at ``q``;
    ``alpha`` the angle between ``z_e`` and ``z_d`` [rad]; the task-limit ``state`` codes
    (indices into :data:`~vico.control.limits.STATES`); ``at_joint_limit`` (a joint at its
    position limit after the step); ``speed_ratio`` (largest joint speed of the applied command
    over its limit, at most 1: the command is scaled to the limits) and ``speed_demand_ratio``
    (the same of the law's unscaled command: above 1 where it was scaled down).

    With a truth (:func:`simulate`'s ``truth``): ``e_P_true = x_d_true - x`` [m] ``(K, 3)`` and
    ``e_rp_true = f_d - z_d_true^T z_e`` ``(K,)``, the errors against the task of the true
    camera pose at each step's stamp (NaN where the step is outside the truth's time span);
    ``None`` without a truth.
    """

    law: str
    ts: float
    t: F64
    stamps_ns: NDArray[np.int64]
    q: F64
    q_dot: F64
    x_d: F64
    z_d: F64
    x: F64
    e_P: F64
    e_rp: F64
    alpha: F64
    state: NDArray[np.int8]
    at_joint_limit: NDArray[np.bool_]
    speed_ratio: F64
    speed_demand_ratio: F64
    sigma_min: F64
    qp_failures: int = 0
    e_P_true: F64 | None = None
    e_rp_true: F64 | None = None
    #: The robot's base in the world frame (4 x 4; the identity: the base at the origin).
    T_world_base: F64 = field(default_factory=_identity4)

    #: The categories of the ``state`` column, in order (:data:`~vico.control.limits.STATES`;
    #: the codes in :attr:`state` index them).
    STATE_CATEGORIES: ClassVar[tuple[str, ...]] = tuple(s.value for s in STATES)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def e_P_norm(self) -> F64:
        """``||e_P||`` per step [m]."""
        return np.asarray(np.linalg.norm(self.e_P, axis=1), dtype=np.float64)

    @property
    def has_truth(self) -> bool:
        """Whether the run was scored against a truth (``e_P_true``, ``e_rp_true``)."""
        return self.e_P_true is not None and self.e_rp_true is not None

    def states(self) -> list[TaskState]:
        return [STATES[int(c)] for c in self.state]

    def summary(self) -> dict[str, Any]:
        """Summary figures: max and RMS of ``||e_P||`` [m] and ``|e_rp|``, the peak applied and
        demanded speed ratios, the time holding and the time at joint limits [s], the largest
        pointing angle [deg]; with a truth, max and RMS of ``||e_P_true||`` [m] and
        ``|e_rp_true|`` over the steps inside the truth's time span."""
        e_P = self.e_P_norm
        e_rp = np.abs(self.e_rp)
        holding = self.state == STATE_CODES[TaskState.HOLDING]
        out: dict[str, Any] = {
            "law": self.law,
            "e_P_max": float(e_P.max()),
            "e_P_rms": float(np.sqrt(np.mean(e_P**2))),
            "e_rp_max": float(e_rp.max()),
            "e_rp_rms": float(np.sqrt(np.mean(e_rp**2))),
            "q_dot_peak_ratio": float(self.speed_ratio.max()),
            "q_dot_demand_peak_ratio": float(self.speed_demand_ratio.max()),
            "time_holding_s": float(holding.sum()) * self.ts,
            "time_at_joint_limits_s": float(self.at_joint_limit.sum()) * self.ts,
            "alpha_max_deg": float(np.degrees(self.alpha.max())),
            "duration_s": float(self.t[-1]),
            "steps": len(self),
            "qp_failures": int(self.qp_failures),
        }
        if self.e_P_true is not None and self.e_rp_true is not None:
            e_P_true = np.linalg.norm(self.e_P_true, axis=1)
            e_rp_true = np.abs(self.e_rp_true)
            e_P_true = e_P_true[np.isfinite(e_P_true)]
            e_rp_true = e_rp_true[np.isfinite(e_rp_true)]
            out["e_P_true_max"] = float(e_P_true.max())
            out["e_P_true_rms"] = float(np.sqrt(np.mean(e_P_true**2)))
            out["e_rp_true_max"] = float(e_rp_true.max())
            out["e_rp_true_rms"] = float(np.sqrt(np.mean(e_rp_true**2)))
        return out

    def metrics(self) -> dict[str, Any]:
        """The ``control.*`` keys of ``metrics.json`` (the README's table); the
        ``control.e_P_true_*`` and ``control.e_rp_true_*`` keys only with a truth."""
        s = self.summary()
        keys = [
            "law",
            "e_P_max",
            "e_P_rms",
            "e_rp_max",
            "e_rp_rms",
            "q_dot_peak_ratio",
            "q_dot_demand_peak_ratio",
            "time_holding_s",
            "time_at_joint_limits_s",
        ]
        if self.has_truth:
            keys += ["e_P_true_max", "e_P_true_rms", "e_rp_true_max", "e_rp_true_rms"]
        return {f"control.{k}": s[k] for k in keys}

    def columns(self) -> dict[str, NDArray[Any]]:
        """The per-step table (``control.parquet``) as NumPy columns, in the order and with the
        dtypes of :meth:`to_dataframe`'s: ``stamp_ns`` (int64), ``t``, ``q1..q7``,
        ``q_dot1..q_dot7``, ``x_d_x..x_d_z``, ``z_d_*``, ``x_*``, ``e_P_*``, ``e_P_norm``,
        ``e_rp``, ``alpha_deg`` (float64), ``state`` (str: the task-limit state of each step,
        a categorical column of :meth:`to_dataframe` whose categories are, in order,
        :attr:`STATE_CATEGORIES`), ``at_joint_limit`` (bool), ``speed_ratio`` (applied),
        ``speed_demand_ratio`` (unscaled), ``sigma_min`` (float64), and with a truth
        ``e_P_true_x..e_P_true_z``, ``e_rp_true`` (float64, NaN outside the truth's time span).
        Each array is a fresh contiguous copy."""
        data: dict[str, NDArray[Any]] = {"stamp_ns": self.stamps_ns.copy(), "t": self.t.copy()}
        n = self.q.shape[1]
        for j in range(n):
            data[f"q{j + 1}"] = self.q[:, j].copy()
        for j in range(n):
            data[f"q_dot{j + 1}"] = self.q_dot[:, j].copy()
        for name, array in (("x_d", self.x_d), ("z_d", self.z_d), ("x", self.x), ("e_P", self.e_P)):
            for j, axis in enumerate("xyz"):
                data[f"{name}_{axis}"] = array[:, j].copy()
        data["e_P_norm"] = self.e_P_norm
        data["e_rp"] = self.e_rp.copy()
        data["alpha_deg"] = np.degrees(self.alpha)
        data["state"] = np.array(self.STATE_CATEGORIES)[self.state]
        data["at_joint_limit"] = self.at_joint_limit.copy()
        data["speed_ratio"] = self.speed_ratio.copy()
        data["speed_demand_ratio"] = self.speed_demand_ratio.copy()
        data["sigma_min"] = self.sigma_min.copy()
        if self.e_P_true is not None and self.e_rp_true is not None:
            for j, axis in enumerate("xyz"):
                data[f"e_P_true_{axis}"] = self.e_P_true[:, j].copy()
            data["e_rp_true"] = self.e_rp_true.copy()
        return data

    def to_dataframe(self) -> pd.DataFrame:
        """One row per control step (the table written as ``control.parquet``): the columns of
        :meth:`columns`, ``state`` as a categorical of :attr:`STATE_CATEGORIES`."""
        import pandas as pd

        data: dict[str, Any] = dict(self.columns())
        data["state"] = pd.Categorical(data["state"], categories=list(self.STATE_CATEGORIES))
        return pd.DataFrame(data)


def _latency_of(latency: float | ArrayLike, source: PoseSource) -> F64 | float | None:
    """``latency`` [s] checked and aligned with the usable poses of ``source``: ``None`` when
    it is zero everywhere, a number for a :class:`CameraPath`, else one value per usable pose
    (a :class:`PoseEstimate` list's values are one per element, LOST ones dropped)."""
    try:
        values = np.asarray(latency, dtype=np.float64)
    except (TypeError, ValueError):
        msg = f"latency must be a number of seconds or one per pose, got {latency!r}"
        raise ControlError(msg) from None
    if values.ndim == 0:
        value = float(values)
        if not (math.isfinite(value) and value >= 0.0):
            msg = f"latency must be a finite number of seconds >= 0, got {value}"
            raise ControlError(msg)
        if value == 0.0:
            return None
        if isinstance(source, CameraPath):
            return value
        values = np.full(len(source), value)
    elif values.ndim != 1:
        msg = f"latency must be a number of seconds or one per pose, got an array of shape {values.shape}"
        raise ControlError(msg)
    elif isinstance(source, CameraPath):
        msg = "a camera path takes one latency [s], not one per pose"
        raise ControlError(msg)
    count = len(source)
    if len(values) != count:
        msg = f"latency has {len(values)} values for the source's {count} poses (one per pose)"
        raise ControlError(msg)
    bad = ~np.isfinite(values) | (values < 0.0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        msg = f"latency must be finite and >= 0 [s]: value {k} is {values[k]}"
        raise ControlError(msg)
    if not isinstance(source, Trajectory):
        usable = np.array([e.status is not Status.LOST for e in source], dtype=bool)
        values = values[usable]
    if not (values > 0.0).any():
        return None
    return values.astype(np.float64, copy=True)


def _base_world(T_world_base: ArrayLike | None) -> tuple[F64, F64 | None]:
    """``T_world_base`` checked (4 x 4, a rigid transform) and its inverse ``T_base_world``
    (``None`` for the identity: no transform at all)."""
    if T_world_base is None:
        return np.eye(4), None
    try:
        T = np.array(T_world_base, dtype=np.float64)
    except (TypeError, ValueError):
        msg = "T_world_base must be a 4 x 4 matrix of numbers"
        raise ControlError(msg) from None
    if T.shape != (4, 4):
        msg = f"T_world_base must be 4 x 4, got shape {T.shape}"
        raise ControlError(msg)
    if not np.isfinite(T).all():
        msg = "T_world_base has NaN or infinite entries"
        raise ControlError(msg)
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) <= 0.0:
        msg = "T_world_base: its upper-left 3 x 3 block is not a rotation matrix"
        raise ControlError(msg)
    if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-12:
        msg = f"T_world_base: its last row must be [0, 0, 0, 1], got {T[3].tolist()}"
        raise ControlError(msg)
    if np.array_equal(T, np.eye(4)):
        return T, None
    inverse = np.eye(4)
    inverse[:3, :3] = R.T
    inverse[:3, 3] = -R.T @ T[:3, 3]
    return T, inverse


def _truth_at_control_times(
    truth: PoseSource, start_ns: int, t: F64, stamps: NDArray[np.int64], T_base_world: F64 | None
) -> tuple[F64, NDArray[np.bool_]]:
    """True camera poses ``(K, 4, 4)`` at the control times ``t`` [s] from ``start_ns`` (the
    absolute ``stamps``), in the base frame when ``T_base_world`` is given: a stream
    interpolated (positions linearly, rotations along the shorter arc, as the run's
    ``interpolate`` reference), a camera path sampled exactly (its time 0 is stamp 0); and
    which steps lie inside the truth's time span (the others are NaN)."""
    if isinstance(truth, CameraPath):
        times = t if start_ns == 0 else start_ns * 1e-9 + t
        inside = (times >= -1e-12) & (times <= truth.duration_s + 1e-12)
        T = truth.sample(np.clip(times, 0.0, truth.duration_s)).poses()
        if T_base_world is not None:
            T = np.matmul(T_base_world, T)
    else:
        stream = _to_base(pose_stream(truth, "truth"), T_base_world)
        rel = (stream.stamps_ns - start_ns).astype(np.float64) * 1e-9
        _, _, _, p, R = _interpolated(stream, rel, t, "truth")
        T = _poses(p, R)
        inside = (stamps >= stream.stamps_ns[0]) & (stamps <= stream.stamps_ns[-1])
    T[~inside] = np.nan
    return T, inside


def _true_errors(
    truth: PoseSource,
    start_ns: int,
    t: F64,
    stamps: NDArray[np.int64],
    T_base_world: F64 | None,
    sphere: TaskLimitSphere,
    config: ControlConfig,
    z_e: F64,
    x_d: F64,
    z_d: F64,
    e_P: F64,
    e_rp: F64,
) -> tuple[F64, F64]:
    """``e_P_true`` ``(K, 3)`` [m] and ``e_rp_true`` ``(K,)`` (base frame): the errors of the
    recorded configurations (approach axes ``z_e`` ``(K, 3)``) against the task of the true
    camera poses (task limits and the holding rule of :func:`control_references`), as ``(x_d_true - x_d) + e_P`` and
    ``e_rp + (z_d - z_d_true)^T z_e``: equal to ``x_d_true - x``, ``f_d - z_d_true^T z_e``, and
    exactly the run's own errors where the true task is the run's."""
    T_true, inside = _truth_at_control_times(truth, start_ns, t, stamps, T_base_world)
    if not inside.any():
        first, last = int(stamps[0]), int(stamps[-1])
        msg = f"truth: no pose within the run's time span ({first} to {last} ns)"
        raise ControlError(msg)
    try:
        x_true, z_true, _, _, _ = control_references(T_true[inside], sphere, config)
    except ControlError as exc:
        raise ControlError(f"truth: {exc}") from None
    x_d_true = np.full_like(x_d, np.nan)
    z_d_true = np.full_like(z_d, np.nan)
    x_d_true[inside] = x_true
    z_d_true[inside] = z_true
    dz = z_d - z_d_true
    e_rp_true = e_rp + (dz[:, 0] * z_e[:, 0] + dz[:, 1] * z_e[:, 1] + dz[:, 2] * z_e[:, 2])
    return (x_d_true - x_d) + e_P, e_rp_true


def simulate(
    source: PoseSource,
    law: str = "ta",
    config: ControlConfig | None = None,
    *,
    robot: KukaLWR4 | None = None,
    duration_s: float | None = None,
    q_seed: ArrayLike | None = None,
    q0: ArrayLike | None = None,
    progress: Callable[[int, int], None] | None = None,
    strict_start: bool = True,
    truth: PoseSource | None = None,
    latency: float | ArrayLike = 0.0,
    T_world_base: ArrayLike | None = None,
) -> TrackingResult:
    """Run the closed loop on ``source`` with the law ``law`` (``ta``, ``pg``, ``qp``).

    ``source`` is a :class:`Trajectory`, a sequence of :class:`PoseEstimate` (LOST skipped;
    ``velocity`` used as feed-forward when ``config.feed_forward``) or a :class:`CameraPath`
    (sampled exactly at the control times, its exact velocities as the ideal feed-forward). The
    robot starts at ``q0`` if given, else at a configuration solving the first task exactly from
    ``q_seed`` (with ``strict_start=False``, at the closest configuration when the first task
    cannot be solved, e.g. a replayed camera pose the arm cannot reach). Each step: errors and
    command at ``q_k``, then ``q_{k+1} = q_k + Ts q_dot_k`` clamped to the joint limits.
    ``progress(done, total)`` is called every 500 steps.

    ``truth`` (a :class:`Trajectory`, :class:`PoseEstimate` sequence or :class:`CameraPath`,
    in the source's world frame): the true camera poses, interpolated at each step's stamp
    (positions linearly, rotations by slerp; NaN outside the truth's time span), give the true
    task (same ``h``, ``d``, task limits and holding rule as the run) and the errors
    ``e_P_true``, ``e_rp_true`` of the run's configurations against it. Where the run's own
    reference is the interpolated truth (``truth`` is the source with ``reference =
    "interpolate"``, or a camera path), they equal ``e_P``, ``e_rp`` exactly; a held
    reference (``hold``) lags the true task between samples, and that lag is in the true error.

    ``latency`` [s], a number or one per pose of the source (one per element of a
    :class:`PoseEstimate` list, LOST ones included): the pose stamped ``s`` reaches the
    controller at ``s + latency``; between arrivals the newest arrived pose is held (before the
    first arrival, the first pose); ``config.predict`` extrapolates it to the control instant.
    A non-zero latency needs ``reference = "hold"``. The control steps still span the source's
    stamps (poses arriving after the last stamp are not used). Latency 0 is the run without it.

    ``T_world_base`` (4 x 4 rigid transform, default the identity): the robot's base in the
    world frame. The source and the truth are moved into the base frame (``T_base_world
    T_world_cam``, velocities rotated), the loop runs there (the task-limit sphere at the
    shoulder, the kinematics of the base at the origin), and ``x_d``, ``z_d``, ``x``, ``e_P``
    and ``e_P_true`` are returned in the world frame.
    """
    config = ControlConfig() if config is None else config
    robot = KukaLWR4(tool_offset=config.tool_offset) if robot is None else robot
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        msg = f"duration must be positive [s], got {duration_s}"
        raise ControlError(msg)
    T_wb, T_bw = _base_world(T_world_base)
    plan = _plan(source, config, robot, duration_s, latency, T_bw)
    loop = _Loop(robot, law, config, plan, q_seed, q0, strict_start)
    loop.run(plan, len(plan.t), progress)
    return loop.result(plan, truth, T_wb, T_bw)


def _last_usable_ns(source: Trajectory | Sequence[PoseEstimate]) -> int | None:
    """The stamp of a stream's last usable pose (``None`` without one)."""
    if isinstance(source, Trajectory):
        return int(source.stamps_ns[-1]) if len(source) else None
    for e in reversed(source):
        if e.status is not Status.LOST:
            return int(e.stamp_ns)
    return None


def _rows(plan: _Plan, part: slice, copy: bool = True) -> tuple[NDArray[Any], ...]:
    """``plan``'s control times, references and state codes over the steps ``part``."""
    arrays = (plan.t, plan.X_d, plan.Z_d, plan.X_d_dot, plan.Z_d_dot, plan.codes)
    return tuple(a[part].copy() if copy else a[part] for a in arrays)


class StreamingSimulation:
    """:func:`simulate` run ahead while its pose stream is still arriving.

    :meth:`advance` takes the stream received so far (a :class:`Trajectory` or a list of
    :class:`PoseEstimate`, each call a longer prefix of the same stream) and runs the closed
    loop over the control steps that poses to come cannot change: those before the last
    usable pose's stamp (every later pose has a later stamp; ``hold``, ``interpolate``,
    ``predict`` and latencies are all causal up to there). :meth:`finish` takes the whole
    stream and returns what ``simulate(source, law, config, strict_start=strict_start,
    truth=truth, latency=latency, T_world_base=T_world_base)`` returns, bit for bit: it
    plans the whole run, checks that the steps already taken tracked exactly its references
    (and started from its first one), and takes the remaining steps; should they differ (a
    prefix whose first usable task differs, say), it runs the loop again from the start. So
    the result never depends on how the stream was cut; only the time does.
    """

    def __init__(
        self,
        law: str = "ta",
        config: ControlConfig | None = None,
        *,
        robot: KukaLWR4 | None = None,
        strict_start: bool = True,
        T_world_base: ArrayLike | None = None,
    ) -> None:
        self.law = law
        self.config = ControlConfig() if config is None else config
        self.robot = KukaLWR4(tool_offset=self.config.tool_offset) if robot is None else robot
        self.strict_start = strict_start
        self._T_wb, self._T_bw = _base_world(T_world_base)
        self._loop: _Loop | None = None
        #: the references each piece of the loop tracked (copies of its plan's rows ``lo:hi``,
        #: so that memory stays in the steps, not in the number of pieces), all from the
        #: start stamp ``_start_ns``
        self._plans: list[tuple[int, int, tuple[NDArray[Any], ...]]] = []
        self._start_ns = 0
        #: times :meth:`finish` found the steps taken ahead unusable and started again
        self.restarts = 0

    @property
    def steps_ahead(self) -> int:
        """Control steps taken so far."""
        return self._loop.k if self._loop is not None else 0

    def advance(
        self, source: Trajectory | Sequence[PoseEstimate], latency: float | ArrayLike = 0.0
    ) -> int:
        """Run the steps the prefix ``source`` (with its latencies, as :func:`simulate`
        takes them) settles; returns the steps taken so far. A prefix that cannot be planned
        yet (no usable pose, none inside the task limits) takes none."""
        last = _last_usable_ns(source)
        if last is None:
            return self.steps_ahead
        try:
            plan = _plan(source, self.config, self.robot, None, latency, self._T_bw)
        except ControlError:
            return self.steps_ahead
        settled = (last - plan.start_ns) * 1e-9 - 1e-6
        stop = int(np.searchsorted(plan.t, settled, side="left"))
        done = self.steps_ahead
        if stop <= done:
            return done
        if self._loop is not None and not self._agrees(plan):
            self._loop, self._plans = None, []
            done = 0
        if self._loop is None:
            try:
                self._loop = _Loop(
                    self.robot, self.law, self.config, plan, strict_start=self.strict_start
                )
            except ControlError:
                return 0
            self._start_ns = plan.start_ns
        self._loop.run(plan, stop)
        self._plans.append((done, stop, _rows(plan, slice(done, stop))))
        return stop

    def _agrees(self, plan: _Plan) -> bool:
        """Whether ``plan`` has the references the loop tracked over the steps taken."""
        if plan.start_ns != self._start_ns:
            return False
        for lo, hi, rows in self._plans:
            if len(plan.t) < hi:
                return False
            mine = _rows(plan, slice(lo, hi), copy=False)
            if not all(np.array_equal(a, b) for a, b in zip(rows, mine, strict=True)):
                return False
        return True

    def finish(
        self,
        source: PoseSource,
        *,
        truth: PoseSource | None = None,
        latency: float | ArrayLike = 0.0,
    ) -> TrackingResult:
        """The whole run on the complete ``source`` (see the class)."""
        plan = _plan(source, self.config, self.robot, None, latency, self._T_bw)
        loop = self._loop
        if loop is not None and not self._agrees(plan):
            self.restarts += 1
            loop = None
        if loop is None:
            loop = _Loop(self.robot, self.law, self.config, plan, strict_start=self.strict_start)
        self._loop, self._plans = None, []
        loop.run(plan, len(plan.t))
        return loop.result(plan, truth, self._T_wb, self._T_bw)


@dataclass(frozen=True)
class _Plan:
    """The references of a run at its control times: what the closed loop tracks."""

    start_ns: int
    t: F64  # control times [s] from start_ns
    X_d: F64
    Z_d: F64
    X_d_dot: F64
    Z_d_dot: F64
    codes: NDArray[np.int8]
    sphere: TaskLimitSphere


def _plan(
    source: PoseSource,
    config: ControlConfig,
    robot: KukaLWR4,
    duration_s: float | None,
    latency: float | ArrayLike,
    T_bw: F64 | None,
) -> _Plan:
    """The camera at the control times, in the base frame, through the task limits."""
    lags = _latency_of(latency, source)
    if lags is not None and config.reference != "hold":
        msg = "a latency needs reference='hold' (the controller holds the latest arrived pose), not 'interpolate'"
        raise ControlError(msg)
    try:
        start_ns, t, T_cam, v, w = _camera_at_control_times(source, config, duration_s, lags, T_bw)
    except DataError as exc:
        raise ControlError(str(exc)) from None
    sphere = TaskLimitSphere(tuple(float(c) for c in robot.shoulder), config.sphere_radius)  # type: ignore[arg-type]
    X_d, Z_d, X_d_dot, Z_d_dot, codes = control_references(T_cam, sphere, config, v, w)
    return _Plan(start_ns, t, X_d, Z_d, X_d_dot, Z_d_dot, codes, sphere)


class _Loop:
    """The closed loop from its initial configuration, run in pieces: :meth:`run` takes the
    steps up to a given one, :meth:`result` makes the :class:`TrackingResult`. The steps are
    the same whether they run at once or in pieces."""

    def __init__(
        self,
        robot: KukaLWR4,
        law: str,
        config: ControlConfig,
        plan: _Plan,
        q_seed: ArrayLike | None = None,
        q0: ArrayLike | None = None,
        strict_start: bool = True,
    ) -> None:
        self.robot = robot
        self.config = config
        self.controller = Controller(robot, law, config)
        if q0 is None:
            q = initial_configuration(
                robot,
                plan.X_d[0],
                plan.Z_d[0],
                config.alpha_d,
                q_seed,
                config.epsilon,
                config.lambda_max,
                strict=strict_start,
            )
        else:
            q = np.array(q0, dtype=np.float64).reshape(robot.n)
            if not robot.limits.contains(q):
                msg = f"initial configuration {np.round(q, 4).tolist()} is outside the joint limits"
                raise ControlError(msg)
        self.q = q
        self.k = 0  # steps taken
        self._ref = Reference(
            plan.X_d[0], plan.Z_d[0], plan.X_d_dot[0], plan.Z_d_dot[0], TaskState.FEASIBLE
        )
        # per-step records kept as Python lists of the fresh arrays each step makes, stacked after
        self.qs: list[F64] = []
        self.outs: list[StepResult] = []
        self.sigmas: list[float] = []
        self.clamped: list[int] = []

    def run(
        self, plan: _Plan, stop: int, progress: Callable[[int, int], None] | None = None
    ) -> None:
        """Steps ``k`` up to ``stop`` (exclusive) on ``plan``'s references."""
        K = len(plan.t)
        start = self.k
        if stop <= start:
            return
        lower, upper = self.robot.limits.lower, self.robot.limits.upper
        bounds = list(zip(lower.tolist(), upper.tolist(), strict=True))
        ts = self.config.ts
        ref = self._ref
        step = self.controller.step
        the_law = self.controller.law
        qs, outs, sigmas, clamped = self.qs, self.outs, self.sigmas, self.clamped
        q = self.q
        piece = slice(start, stop)
        rows = zip(
            list(plan.X_d[piece]),
            list(plan.Z_d[piece]),
            list(plan.X_d_dot[piece]),
            list(plan.Z_d_dot[piece]),
            strict=True,
        )
        for k, (x_d, z_d, x_d_dot, z_d_dot) in enumerate(rows, start):
            ref.x_d, ref.z_d, ref.x_d_dot, ref.z_d_dot = x_d, z_d, x_d_dot, z_d_dot
            out = step(q, ref)
            qs.append(q)
            outs.append(out)
            sigmas.append(the_law.sigma_min)
            q = q + ts * out.q_dot
            for value, (lo, hi) in zip(q.tolist(), bounds, strict=True):
                if value < lo or value > hi:  # clamp the integrated configuration to the limits
                    q = np.minimum(np.maximum(q, lower), upper)
                    clamped.append(k)
                    break
            if progress is not None and (k % 500 == 0 or k == K - 1):
                progress(k + 1, K)
        self.q = q
        self.k = stop

    def result(
        self,
        plan: _Plan,
        truth: PoseSource | None,
        T_wb: F64,
        T_bw: F64 | None,
    ) -> TrackingResult:
        """The run of every step of ``plan`` (:meth:`run` has taken them all)."""
        robot = self.robot
        config = self.config
        controller = self.controller
        outs = self.outs
        K = len(plan.t)
        assert self.k == K, "the loop has not taken every step"
        t, start_ns, X_d, Z_d, codes = plan.t, plan.start_ns, plan.X_d, plan.Z_d, plan.codes
        lower, upper = robot.limits.lower, robot.limits.upper
        ts = config.ts
        Q = np.array(self.qs)
        QD = np.array([o.q_dot for o in outs])
        EP = np.array([o.e_P for o in outs])
        ERP = np.array([o.e_rp for o in outs])
        F = np.array([o.f for o in outs])
        DEMAND = np.array([o.speed_ratio for o in outs])
        # the applied command is the demand scaled down to the limits where it exceeded them: its
        # ratio is 1 there by construction (values up to 1e-12 above are the division's rounding)
        RATIO = np.max(np.abs(QD) * (1.0 / robot.limits.velocity), axis=1)  # as Controller.step
        RATIO[(RATIO > 1.0) & (RATIO <= 1.0 + 1e-12)] = 1.0
        SIGMA = np.array(self.sigmas)
        AT = np.zeros(K, dtype=bool)
        AT[self.clamped] = True
        # at_joint_limit: the step ended with a joint at (clamped to) its limit, or started there
        AT |= ((lower >= Q) | (upper <= Q)).any(axis=1)
        alpha = np.arccos(np.clip(F, -1.0, 1.0))
        stamps = start_ns + np.round(t * 1e9).astype(np.int64)
        EP_true = ERP_true = None
        if truth is not None:
            ZE = np.array([o.z_e for o in outs])
            EP_true, ERP_true = _true_errors(
                truth, start_ns, t, stamps, T_bw, plan.sphere, config, ZE, X_d, Z_d, EP, ERP
            )
        if T_bw is not None:  # base frame -> world frame
            R_wb, p_wb = T_wb[:3, :3], T_wb[:3, 3]
            X_d = X_d @ R_wb.T + p_wb
            Z_d = Z_d @ R_wb.T
            EP = EP @ R_wb.T
            if EP_true is not None:
                EP_true = EP_true @ R_wb.T
        x = X_d - EP
        return TrackingResult(
            law=controller.law.name,
            ts=ts,
            t=t,
            stamps_ns=stamps,
            q=Q,
            q_dot=QD,
            x_d=X_d,
            z_d=Z_d,
            x=x,
            e_P=EP,
            e_rp=ERP,
            alpha=alpha,
            state=codes,
            at_joint_limit=AT,
            speed_ratio=RATIO,
            speed_demand_ratio=DEMAND,
            sigma_min=SIGMA,
            qp_failures=int(getattr(controller.law, "failures", 0)),
            e_P_true=EP_true,
            e_rp_true=ERP_true,
            T_world_base=T_wb,
        )
