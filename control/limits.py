"""Task limits (section IV-C, Fig. 7) and joint limits.

The task-limit sphere of radius ``R`` at the shoulder decides, for each camera pose, whether
the task point is used as is (``feasible``), moved along the line of sight onto the sphere
(``projected``), or whether the robot keeps the last feasible reference (``holding``). Joint
limits: a null-space gradient that pushes joints away from their ends, velocity scaling, and
clamping of the integrated configuration.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vico.datasets.errors import ControlError

from .robot import JointLimits

__all__ = [
    "STATES",
    "STATE_CODES",
    "Reference",
    "TaskLimitSphere",
    "TaskLimiter",
    "TaskState",
    "clamp_to_limits",
    "joint_limit_gradient",
    "scale_to_velocity_limits",
]

F64 = NDArray[np.float64]


class TaskState(enum.StrEnum):
    """What the task limits made of a camera pose."""

    FEASIBLE = "feasible"  # the task point x_d lies inside the sphere
    PROJECTED = "projected"  # x_d moved along the line of sight onto the sphere
    HOLDING = "holding"  # no usable intersection: the last feasible reference is kept


#: The states in the order of their integer codes in per-step arrays.
STATES: tuple[TaskState, ...] = tuple(TaskState)
STATE_CODES: dict[TaskState, int] = {s: i for i, s in enumerate(STATES)}


@dataclass(slots=True, eq=False)
class Reference:
    """The task reference of one control step, world frame.

    ``x_d`` [m], ``z_d`` (unit), their rates ``x_d_dot`` [m/s] and ``z_d_dot`` [1/s] (zero when
    there is no feed-forward or while holding), and the task-limit ``state``.
    """

    x_d: F64
    z_d: F64
    x_d_dot: F64
    z_d_dot: F64
    state: TaskState

    def copy(self) -> Reference:
        return Reference(
            self.x_d.copy(), self.z_d.copy(), self.x_d_dot.copy(), self.z_d_dot.copy(), self.state
        )


@dataclass(frozen=True, slots=True)
class TaskLimitSphere:
    """The limit of the visual coordination task: a sphere at the shoulder ``centre`` [m] of
    ``radius`` [m] (``R = 1 m`` in the paper), world frame."""

    centre: tuple[float, float, float]
    radius: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.radius) and self.radius > 0):
            msg = f"task-limit sphere radius must be positive [m], got {self.radius}"
            raise ControlError(msg)

    def resolve(
        self,
        T_world_cam: ArrayLike,
        h: float,
        d: float,
        velocity: tuple[ArrayLike, ArrayLike] | None = None,
    ) -> Reference:
        """The reference for one camera pose ``T_world_cam``, by the cases of Fig. 7.

        With the eyes ``e = p_c + h y_c`` and the line of sight ``e + t z_c`` (the camera's,
        shifted by ``h``), the nominal task point is ``x = e + d z_c``:

        - ``x`` inside the sphere: ``feasible``, ``x_d = x``;
        - ``x`` outside, the eyes outside and the line of sight entering the sphere ahead
          (``t > 0``): ``projected``, ``x_d`` is the entry point (P2 in Fig. 7);
        - otherwise (no intersection, or the eyes inside and looking out of the workspace):
          ``holding``; the returned ``x_d`` is the nominal point and the caller keeps its
          last feasible reference.

        ``z_d = -z_c`` in every case. ``velocity`` = ``(v [m/s], omega [rad/s])`` of the camera
        (world frame) gives the rates of ``x_d`` and ``z_d`` (zero while holding).
        """
        T = np.asarray(T_world_cam, dtype=np.float64).reshape(1, 4, 4)
        v = w = None
        if velocity is not None:
            v = np.asarray(velocity[0], dtype=np.float64).reshape(1, 3)
            w = np.asarray(velocity[1], dtype=np.float64).reshape(1, 3)
        x_d, z_d, x_d_dot, z_d_dot, codes = self.resolve_many(T, h, d, v, w)
        return Reference(x_d[0], z_d[0], x_d_dot[0], z_d_dot[0], STATES[int(codes[0])])

    def resolve_many(
        self,
        T_world_cam: F64,
        h: float,
        d: float,
        v: F64 | None = None,
        omega: F64 | None = None,
    ) -> tuple[F64, F64, F64, F64, NDArray[np.int8]]:
        """:meth:`resolve` for ``N`` poses ``(N, 4, 4)`` at once, with optional camera velocities
        ``v``, ``omega`` ``(N, 3)``: ``x_d``, ``z_d``, ``x_d_dot``, ``z_d_dot`` ``(N, 3)`` and the
        state codes ``(N,)`` (indices into :data:`STATES`)."""
        T = np.asarray(T_world_cam, dtype=np.float64)
        R = T[:, :3, :3]
        u = R[:, :, 2]
        y = R[:, :, 1]
        eyes = T[:, :3, 3] + h * y
        x = eyes + d * u
        z_d = -u
        s = np.asarray(self.centre, dtype=np.float64)
        r2 = self.radius * self.radius
        a = eyes - s
        inside = np.einsum("ij,ij->i", x - s, x - s) <= r2
        b = np.einsum("ij,ij->i", a, u)
        c = np.einsum("ij,ij->i", a, a) - r2
        disc = b * b - c
        root = np.sqrt(np.maximum(disc, 0.0))
        t_entry = -b - root
        projected = ~inside & (c > 0.0) & (disc >= 0.0) & (t_entry > 0.0)
        holding = ~inside & ~projected
        t = np.where(projected, t_entry, d)
        x_d = eyes + t[:, None] * u
        codes = np.where(
            inside, STATE_CODES[TaskState.FEASIBLE], STATE_CODES[TaskState.PROJECTED]
        ).astype(np.int8)
        codes[holding] = STATE_CODES[TaskState.HOLDING]
        x_d_dot = np.zeros_like(x_d)
        z_d_dot = np.zeros_like(x_d)
        if v is not None and omega is not None:
            v = np.asarray(v, dtype=np.float64)
            w = np.asarray(omega, dtype=np.float64)
            e_dot = v + h * np.cross(w, y)
            u_dot = np.cross(w, u)
            # projected: t solves |a + t u|^2 = R^2, t = -a.u - sqrt((a.u)^2 - |a|^2 + R^2)
            b_dot = np.einsum("ij,ij->i", e_dot, u) + np.einsum("ij,ij->i", a, u_dot)
            disc_dot = 2.0 * b * b_dot - 2.0 * np.einsum("ij,ij->i", a, e_dot)
            safe = root > 1e-9
            t_dot = -b_dot - np.divide(
                disc_dot, 2.0 * root, out=np.zeros_like(root), where=safe & projected
            )
            t_dot = np.where(projected, t_dot, 0.0)
            x_d_dot = e_dot + t_dot[:, None] * u + t[:, None] * u_dot
            z_d_dot = -u_dot
            x_d_dot[holding] = 0.0
            z_d_dot[holding] = 0.0
        return x_d, z_d, x_d_dot, z_d_dot, codes


class TaskLimiter:
    """Applies a :class:`TaskLimitSphere` to a stream of camera poses, keeping the last
    feasible (or projected) reference while the task is out of its limits."""

    def __init__(self, sphere: TaskLimitSphere, h: float, d: float) -> None:
        self.sphere = sphere
        self.h = float(h)
        self.d = float(d)
        self.last: Reference | None = None

    def reset(self, last: Reference | None = None) -> None:
        self.last = None if last is None else last.copy()

    def update(
        self, T_world_cam: ArrayLike, velocity: tuple[ArrayLike, ArrayLike] | None = None
    ) -> Reference:
        """The reference to track for this camera pose; while ``holding`` it is the last
        usable ``x_d``, ``z_d`` with zero rates (or, before any, the nominal one)."""
        ref = self.sphere.resolve(T_world_cam, self.h, self.d, velocity)
        if ref.state is TaskState.HOLDING:
            if self.last is None:
                return ref
            return Reference(
                self.last.x_d, self.last.z_d, np.zeros(3), np.zeros(3), TaskState.HOLDING
            )
        self.last = ref
        return ref


def joint_limit_gradient(q: F64, limits: JointLimits, margin: float) -> F64:
    """Gradient of ``H_lim(q) = 1/2 sum_i d_i^2``, ``d_i`` the depth of joint ``i`` [rad] inside
    the band of width ``margin`` [rad] at either end of its range (zero elsewhere)."""
    hi = limits.upper - margin
    lo = limits.lower + margin
    return np.maximum(q - hi, 0.0) + np.minimum(q - lo, 0.0)


def scale_to_velocity_limits(q_dot: F64, limits: JointLimits) -> tuple[F64, float]:
    """``q_dot`` scaled uniformly so that no joint exceeds its speed limit, and the ratio of
    the largest joint speed to its limit before scaling (above 1 means it was scaled)."""
    ratio = float(np.max(np.abs(q_dot) / limits.velocity))
    if ratio > 1.0:
        return q_dot / ratio, ratio
    return q_dot, ratio


def clamp_to_limits(q: F64, limits: JointLimits) -> tuple[F64, bool]:
    """``q`` clipped to the position limits [rad], and whether any joint touched a limit."""
    clipped = np.clip(q, limits.lower, limits.upper)
    touched = bool(((clipped <= limits.lower) | (clipped >= limits.upper)).any())
    return clipped, touched
