"""The visual coordination task (section IV): the task point ``x_d`` and pointing direction ``z_d``
from the camera pose, the positional task (1) and the relaxed pointing task (2)-(7).

Each task has ``error(q)`` and ``jacobian(q)`` (as in pink); ``jacobian`` is the derivative of
the task value (``k(q)`` or ``f(q)``), so ``d(error)/dt = d(desired)/dt - jacobian @ q_dot``.
The ``*_at`` variants take precomputed :class:`~vico.control.robot.Kinematics` so that a control
step evaluates the kinematics once.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vico.datasets.errors import ControlError

from .robot import Kinematics, KukaLWR4

__all__ = [
    "DEFAULT_ALPHA_D_DEG",
    "DEFAULT_D",
    "DEFAULT_H",
    "PositionTask",
    "RelaxedPointingTask",
    "desired_task",
    "desired_task_rate",
]

F64 = NDArray[np.float64]

#: Eq. (14): eyes ``h`` below the camera [m], task point ``d`` in front of them [m], relaxed
#: pointing angle ``alpha_d`` [deg].
DEFAULT_H = 0.05
DEFAULT_D = 0.2
DEFAULT_ALPHA_D_DEG = 5.0


def desired_task(
    T_world_cam: ArrayLike, h: float = DEFAULT_H, d: float = DEFAULT_D
) -> tuple[F64, F64]:
    """Task point ``x_d`` [m] and pointing direction ``z_d`` (world frame) of a camera pose.

    The camera frame is optical (z along the line of sight, y down): the eyes are ``h`` below
    the camera, ``x_d = p_c + h y_c + d z_c`` lies ``d`` in front of them along the line of
    sight (the paper's Fig. 6 draws ``y_c`` upward, hence its ``-y_c``), and ``z_d = -z_c``
    points back at the eyes.
    """
    T = np.asarray(T_world_cam, dtype=np.float64)
    R = T[:3, :3]
    x_d = T[:3, 3] + h * R[:, 1] + d * R[:, 2]
    z_d = -R[:, 2].copy()
    return x_d, z_d


def desired_task_rate(
    T_world_cam: ArrayLike,
    v: ArrayLike,
    omega: ArrayLike,
    h: float = DEFAULT_H,
    d: float = DEFAULT_D,
) -> tuple[F64, F64]:
    """Rates ``(x_d_dot [m/s], z_d_dot [1/s])`` of :func:`desired_task` for a camera moving with
    linear velocity ``v`` [m/s] and angular velocity ``omega`` [rad/s] (both world frame)."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    R = T[:3, :3]
    w = np.asarray(omega, dtype=np.float64)
    offset = h * R[:, 1] + d * R[:, 2]
    x_d_dot = np.asarray(v, dtype=np.float64) + np.cross(w, offset)
    z_d_dot = -np.cross(w, R[:, 2])
    return x_d_dot, z_d_dot


class PositionTask:
    """Positional task (1): ``e_P = x_d - k(q)`` [m], Jacobian ``J_P = dk/dq`` (3 x n)."""

    def __init__(self, robot: KukaLWR4, x_d: ArrayLike) -> None:
        self.robot = robot
        self.x_d: F64 = np.array(x_d, dtype=np.float64).reshape(3)

    def error_at(self, kin: Kinematics) -> F64:
        return self.x_d - kin.x

    def jacobian_at(self, kin: Kinematics) -> F64:
        return kin.J_P

    def error(self, q: ArrayLike) -> F64:
        """``e_P(q) = x_d - k(q)`` [m], world frame."""
        return self.error_at(self.robot.kinematics(np.asarray(q, dtype=np.float64)))

    def jacobian(self, q: ArrayLike) -> F64:
        """``J_P(q)`` (3 x n) [m/rad], world frame."""
        return self.jacobian_at(self.robot.kinematics(np.asarray(q, dtype=np.float64))).copy()


class RelaxedPointingTask:
    """Relaxed pointing task (2)-(7): keep the angle between ``z_e(q)`` and ``z_d`` at ``alpha_d``.

    ``f(q) = z_d^T z_e(q) = cos(alpha)``, ``f_d = cos(alpha_d)``, ``e_rp = f_d - f(q)``
    (dimensionless), and the 1 x n Jacobian of eq. (6)
    ``J_rp = z_d^T S(z_e)^T J_O = (z_e x z_d)^T J_O``, so that ``df/dt = z_d_dot^T z_e + J_rp q_dot``.
    """

    def __init__(
        self, robot: KukaLWR4, z_d: ArrayLike, alpha_d: float = math.radians(DEFAULT_ALPHA_D_DEG)
    ) -> None:
        if not (math.isfinite(alpha_d) and 0.0 <= alpha_d < math.pi):
            msg = f"relaxed pointing angle alpha_d must lie in [0, pi) rad, got {alpha_d}"
            raise ControlError(msg)
        self.robot = robot
        self.z_d: F64 = np.array(z_d, dtype=np.float64).reshape(3)
        self.alpha_d = float(alpha_d)
        self.f_d = math.cos(alpha_d)

    def value_at(self, kin: Kinematics) -> float:
        """``f = z_d^T z_e``."""
        ze0, ze1, ze2 = kin.z_e.tolist()
        zd0, zd1, zd2 = self.z_d.tolist()
        return zd0 * ze0 + zd1 * ze1 + zd2 * ze2

    def error_at(self, kin: Kinematics) -> float:
        return self.f_d - self.value_at(kin)

    def row_at(self, kin: Kinematics) -> F64:
        """``J_rp`` as a flat (n,) array: ``(z_e x z_d)^T J_O``."""
        ze0, ze1, ze2 = kin.z_e.tolist()
        zd0, zd1, zd2 = self.z_d.tolist()
        c = np.array([ze1 * zd2 - ze2 * zd1, ze2 * zd0 - ze0 * zd2, ze0 * zd1 - ze1 * zd0])
        return c @ kin.J_O

    def error_and_row_at(self, kin: Kinematics, out: F64 | None = None) -> tuple[float, F64]:
        """``(e_rp, J_rp)``: :meth:`error_at` and :meth:`row_at` (the same numbers) from one
        read of ``z_e`` and ``z_d``, ``J_rp`` written into ``out`` (n,) when given."""
        ze0, ze1, ze2 = kin.z_e.tolist()
        zd0, zd1, zd2 = self.z_d.tolist()
        c = np.array([ze1 * zd2 - ze2 * zd1, ze2 * zd0 - ze0 * zd2, ze0 * zd1 - ze1 * zd0])
        row = np.matmul(c, kin.J_O, out=out)
        return self.f_d - (zd0 * ze0 + zd1 * ze1 + zd2 * ze2), row

    def jacobian_at(self, kin: Kinematics) -> F64:
        """``J_rp`` as a (1, n) row."""
        return self.row_at(kin).reshape(1, -1)

    def feed_forward(self, z_d_dot: ArrayLike, kin: Kinematics) -> float:
        """``r_d_dot = -z_d_dot^T z_e`` of eq. (7)."""
        return -float(np.asarray(z_d_dot, dtype=np.float64) @ kin.z_e)

    def value(self, q: ArrayLike) -> float:
        """``f(q) = cos(alpha)``."""
        return self.value_at(self.robot.kinematics(np.asarray(q, dtype=np.float64)))

    def error(self, q: ArrayLike) -> float:
        """``e_rp(q) = cos(alpha_d) - z_d^T z_e(q)``."""
        return self.error_at(self.robot.kinematics(np.asarray(q, dtype=np.float64)))

    def jacobian(self, q: ArrayLike) -> F64:
        """``J_rp(q)`` (1 x n) [1/rad]."""
        return self.jacobian_at(self.robot.kinematics(np.asarray(q, dtype=np.float64)))
