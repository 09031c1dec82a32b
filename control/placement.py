"""Where the robot stands: the pose ``T_world_base`` of the KUKA LWR IV's base in the frame of a
log's camera poses.

The controller models the robot with its base at the origin of its own frame, z up
(:class:`~vico.control.robot.KukaLWR4`). vico's synthetic scenes are built around a base at the
world origin (the table top at z = 0), but a real recording's world frame is wherever its
motion-capture system or SLAM put it, so the base has to be placed: explicitly
(:func:`parse_robot_base`: ``x,y,z[,yaw_deg]``), from the log (:func:`robot_base_from_log`:
synthetic logs carry theirs), or by a search (:func:`choose_robot_base`, ``auto``) for the base
that makes the visual coordination task feasible for the largest share of the camera path.

**Feasible pose.** With the robot's shoulder at ``s`` (world frame, :attr:`KukaLWR4.shoulder`
carried by the base pose), a camera pose ``T_world_cam`` is counted feasible when its task point
``x_d = p_c + h y_c + d z_c`` (:func:`~vico.control.tasks.desired_task`):

- lies inside the task-limit sphere, ``|x_d - s| <= R`` (section IV-C, ``R = sphere_radius``);
- lies beyond the folded arm, ``|x_d - s| >= r_min``: ``r_min`` is the distance from the shoulder
  to the wrist (joint 6) with the elbow (joint 4) at its limit, 0.395 m for the LWR IV; closer
  task points are inside the sphere but out of the arm's reach;
- is in front of the robot: the camera looks back toward it, ``z_c . (s - x_d) > 0``, i.e. the
  eyes ``e = p_c + h y_c`` lie on the far side of ``x_d`` from the shoulder,
  ``(e - x_d) . (x_d - s) > 0`` (``z_d = -z_c`` points from ``x_d`` away from the robot).

**Margin.** ``median_margin_m`` is the median over the feasible poses of ``R - |x_d - s|`` [m],
how far the task points stay inside the sphere (the arm is at full stretch near 0).

**Up and front.** The robot stands on a horizontal surface: the base z axis is the world's up,
a world axis chosen from the camera path (:func:`estimate_up`: the one nearest the cameras'
mean ``-y_c`` over whose horizon they do not look up; motion-capture frames are z- or y-up) or
given. The robot's front is its base's ``-x`` axis (at ``q1 = 0`` the arm leans toward ``-x``;
the paper's simulations and vico's scenes put the person at ``x < 0``), turned toward the median
camera position: ``auto`` on the paper's paths returns a base with the identity's orientation.
Which way the base faces does not change the shares: the shoulder lies on the base z axis.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vico.datasets.errors import ConfigError, ControlError, VicoError
from vico.datasets.logs import METADATA_SCENARIO

from .config import ControlConfig
from .limits import STATE_CODES, TaskLimitSphere, TaskState
from .robot import KukaLWR4

if TYPE_CHECKING:
    from vico.datasets.logs import Log
    from vico.datasets.sim.scene_spec import SceneSpec

__all__ = [
    "MAX_LOOK_UP_DEG",
    "MAX_POSES",
    "Placement",
    "base_pose",
    "check_robot_base",
    "choose_robot_base",
    "estimate_up",
    "folded_reach",
    "parse_robot_base",
    "placement_at",
    "robot_base_from_log",
    "scene_from_log",
]

F64 = NDArray[np.float64]

#: The search evaluates at most this many camera poses, evenly spaced along the stream.
MAX_POSES = 2000
#: The up is a world axis over whose horizon the cameras' mean line of sight rises by at most
#: this much [deg] (see :func:`estimate_up`).
MAX_LOOK_UP_DEG = 20.0
#: The signed world axes, candidates for the up, in the order ties are broken.
_AXES = np.array(
    [
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -1.0],
        [0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0],
        [1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
    ]
)
_AXIS_NAMES = ("+z", "-z", "+y", "-y", "+x", "-x")
#: Below this length the mean of the cameras' ``-y_c`` gives no up (the y axes average out).
_MIN_UP_NORM = 0.2
#: Coarse grid: shoulder offsets up to one sphere radius from the task points' centre in steps of
#: ``radius / _COARSE_STEPS``, on at most :data:`_COARSE_POSES` of the poses (evenly spaced);
#: then :data:`_REFINEMENTS` finer grids of ``+-1`` step each on all the evaluated poses, the
#: step divided by :data:`_REFINE_DIVISIONS` each time.
_COARSE_STEPS = 8
_COARSE_POSES = 500
_REFINEMENTS = 4
_REFINE_DIVISIONS = 2
#: Median shell margins [m] this close to the best are equal: the shoulder nearest the preferred
#: one (the middle of the shell along the mean line of sight) is taken among them.
_SCORE_TOLERANCE = 0.01
#: Candidates times poses evaluated at once [elements]: bounds the search's memory to a few MB
#: (at 2^21 a replay's peak grew by 32 MB with the log, tests/replay/test_memory.py).
_CHUNK_ELEMENTS = 1 << 18


# ----------------------------------------------------------------------------- explicit bases


def base_pose(position: ArrayLike, yaw_deg: float = 0.0) -> F64:
    """``T_world_base`` (4x4) of a base standing at ``position`` [m] on a z-up world, turned by
    ``yaw_deg`` [deg] about world z (its x axis at ``yaw_deg`` from world x)."""
    p = np.asarray(position, dtype=np.float64).reshape(3)
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = p
    return T


def parse_robot_base(text: str, option: str = "--robot-base") -> Literal["auto"] | F64:
    """``"auto"``, or the base pose ``T_world_base`` (4x4) of ``x,y,z`` or ``x,y,z,yaw_deg``
    (metres in the world frame of the log's poses, degrees about world z, the base's z axis
    along world z). Bad input raises :class:`ConfigError` naming ``option`` and the value."""
    raw = text.strip()
    if raw.lower() == "auto":
        return "auto"
    usage = f"{option} must be auto or x,y,z[,yaw_deg], got {text!r}"
    parts = [p.strip() for p in raw.split(",")]
    if not all(parts):
        raise ConfigError(usage)
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ConfigError(usage) from None
    if len(values) not in (3, 4):
        msg = f"{option} takes 3 or 4 numbers x,y,z[,yaw_deg] (metres, degrees), got {len(values)} in {text!r}"
        raise ConfigError(msg)
    if not all(math.isfinite(v) for v in values):
        msg = f"{option} must be finite numbers x,y,z[,yaw_deg], got {text!r}"
        raise ConfigError(msg)
    return base_pose(values[:3], values[3] if len(values) == 4 else 0.0)


def _rigid(value: Any, what: str) -> F64:
    """``value`` as a 4x4 rigid transform, or :class:`ControlError` naming ``what``."""
    try:
        T = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        msg = f"{what} is not a 4x4 matrix of numbers"
        raise ControlError(msg) from None
    if T.shape != (4, 4):
        msg = f"{what} is not a 4x4 matrix (shape {T.shape})"
        raise ControlError(msg)
    if not np.isfinite(T).all():
        msg = f"{what} has NaN or infinite entries"
        raise ControlError(msg)
    R = T[:3, :3]
    if (
        np.abs(R.T @ R - np.eye(3)).max() > 1e-6
        or np.linalg.det(R) <= 0
        or np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-12
    ):
        msg = f"{what} is not a rigid transform (rotation and translation)"
        raise ControlError(msg)
    return T


# ----------------------------------------------------------------------------- logs and scenes


def _scenario_record(log: Log) -> dict[str, str] | None:
    return log.metadata().get(METADATA_SCENARIO)


def robot_base_from_log(log: Log) -> F64 | None:
    """The base pose ``T_world_base`` (4x4) a vico synthetic log carries (the ``robot_base`` key
    of its ``vico.scenario`` metadata record); the identity for synthetic logs written before
    that key (their record has a ``scene``); ``None`` for any other log (TUM folders, real
    recordings), whose base must be given or searched for."""
    record = _scenario_record(log)
    if record is None:
        return None
    text = record.get("robot_base")
    if text is None:
        return np.eye(4) if "scene" in record else None
    what = f"{log.path}: robot_base metadata"
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        msg = f"{what} is not JSON"
        raise ControlError(msg) from None
    return _rigid(value, what)


def scene_from_log(log: Log) -> SceneSpec | None:
    """The synthetic scene (:class:`~vico.datasets.sim.scene_spec.SceneSpec`) a vico synthetic log was
    rendered from (the ``scene`` key of its ``vico.scenario`` record), or ``None``."""
    record = _scenario_record(log)
    if record is None or "scene" not in record:
        return None
    from vico.datasets.sim.scene_spec import scene_spec_from_dict

    what = f"{log.path}: scene metadata"
    try:
        data = json.loads(record["scene"])
    except json.JSONDecodeError:
        msg = f"{what} is not JSON"
        raise ControlError(msg) from None
    if not isinstance(data, dict):
        msg = f"{what} is not a mapping"
        raise ControlError(msg)
    try:
        return scene_spec_from_dict(data, what)
    except VicoError as exc:
        raise ControlError(str(exc)) from None


def check_robot_base(
    T_world_base: ArrayLike, scene: SceneSpec | None, option: str = "--robot-base"
) -> None:
    """Rejects a base whose origin lies inside the synthetic scene's table.

    The table occupies its top extent (``TableSpec.x``, ``.y``, strictly inside) from the floor
    (``RoomSpec.floor_z``) up to its top (``TableSpec.top_z``), both strictly: the slab and the
    space under it between the legs, where the arm would cross the slab. A base on the top
    (``z = top_z``), on the floor or beside the table is accepted. Without a scene (a real log)
    there is nothing to check."""
    T = _rigid(T_world_base, f"{option} base pose")
    if scene is None:
        return
    t, floor = scene.table, scene.room.floor_z
    x, y, z = (float(v) for v in T[:3, 3])
    if t.x[0] < x < t.x[1] and t.y[0] < y < t.y[1] and floor < z < t.top_z:
        msg = (
            f"{option} {x:g},{y:g},{z:g} is inside the table (top at z={t.top_z:g}, extent "
            f"x {t.x[0]:g}..{t.x[1]:g}, y {t.y[0]:g}..{t.y[1]:g}, floor at z={floor:g}); "
            f"stand the robot on its top (z={t.top_z:g}) or beside it"
        )
        raise ControlError(msg)


# ----------------------------------------------------------------------------- placement


@dataclass(frozen=True, eq=False)
class Placement:
    """A base pose and how well the camera path suits it.

    ``T_world_base`` (4x4, world frame of the poses, metres); ``shoulder_m`` the shoulder centre
    in the world frame [m]; ``up`` the base z axis (world frame) and ``up_source`` where it came
    from; ``feasible_share`` (0..1) the share of all ``poses_total`` camera poses whose task is
    feasible by the rule of the module docstring, ``sphere_share`` the share the task-limit
    sphere alone finds feasible (the controller's ``feasible`` state); ``median_margin_m`` the
    median of ``R - |x_d - s|`` over the feasible poses [m] (NaN without any);
    ``median_distance_m`` the median ``|x_d - s|`` over them [m]; ``poses_used`` the poses the
    search evaluated; ``source``: ``auto``, ``given`` or ``log``.
    """

    T_world_base: F64
    shoulder_m: F64
    up: F64
    up_source: str
    feasible_share: float
    sphere_share: float
    median_margin_m: float
    median_distance_m: float
    poses_used: int
    poses_total: int
    source: str

    @property
    def yaw_deg(self) -> float | None:
        """The heading of the base x axis about world z [deg] when the base stands on a z-up
        world (``None`` otherwise): ``base_pose(position, yaw_deg)`` gives the base back."""
        R = self.T_world_base[:3, :3]
        if abs(R[2, 2] - 1.0) > 1e-9:
            return None
        return math.degrees(math.atan2(R[1, 0], R[0, 0]))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (for a run's ``config.json``): ``source``, ``position_m``,
        ``yaw_deg`` (or ``None``), ``up``, ``up_source``, ``shoulder_m``, ``feasible_share``,
        ``sphere_share``, ``median_margin_m``, ``median_distance_m`` (``None`` when NaN),
        ``poses_used``, ``poses_total`` and ``T_world_base`` (nested lists)."""

        def number(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {
            "source": self.source,
            "position_m": [float(v) for v in self.T_world_base[:3, 3]],
            "yaw_deg": self.yaw_deg,
            "up": [float(v) for v in self.up],
            "up_source": self.up_source,
            "shoulder_m": [float(v) for v in self.shoulder_m],
            "feasible_share": float(self.feasible_share),
            "sphere_share": float(self.sphere_share),
            "median_margin_m": number(self.median_margin_m),
            "median_distance_m": number(self.median_distance_m),
            "poses_used": int(self.poses_used),
            "poses_total": int(self.poses_total),
            "T_world_base": self.T_world_base.tolist(),
        }


def folded_reach(robot: KukaLWR4) -> float:
    """Distance [m] from the shoulder to the wrist (the origin of joint 6, where the axes of
    joints 5 to 7 meet) with the elbow (joint 4) bent to its limit: task points closer to the
    shoulder than this are out of the arm's reach (0.395 m for the LWR IV)."""
    import pinocchio as pin

    q = np.zeros(robot.n)
    q[3] = min(abs(robot.limits.lower[3]), abs(robot.limits.upper[3]))
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    return float(np.linalg.norm(np.asarray(data.oMi[6].translation) - robot.shoulder))


def _poses(T_world_cam: ArrayLike) -> F64:
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        msg = f"robot placement: camera poses must be an (N, 4, 4) array, got shape {T.shape}"
        raise ControlError(msg)
    if len(T) == 0:
        msg = "robot placement: no camera poses to place the robot for"
        raise ControlError(msg)
    finite = np.isfinite(T).reshape(len(T), -1).all(axis=1)
    if not finite.all():
        msg = f"robot placement: NaN or infinite camera pose at index {int(np.argmin(finite))}"
        raise ControlError(msg)
    R = T[:, :3, :3]
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    if (err > 1e-6).any():
        msg = f"robot placement: camera pose {int(np.argmax(err))} has no rotation matrix (|R^T R - I| = {err.max():.2g})"
        raise ControlError(msg)
    return T


def _unit(v: F64) -> F64:
    return v / np.linalg.norm(v)


def _estimate_up(T: F64) -> tuple[F64, str]:
    mean = -T[:, :3, 1].mean(axis=0)
    norm = float(np.linalg.norm(mean))
    if norm < _MIN_UP_NORM:
        return np.array([0.0, 0.0, 1.0]), "world +z (the cameras' y axes average out)"
    gaze = T[:, :3, 2].mean(axis=0)
    gaze_norm = float(np.linalg.norm(gaze))
    upright = _AXES @ mean  # mean cosine between -y_c and each axis
    # the sine of the mean line of sight's elevation over each axis's horizon
    elevation = _AXES @ (gaze / gaze_norm) if gaze_norm > 1e-9 else np.zeros(len(_AXES))
    admissible = (upright > 0.0) & (elevation <= math.sin(math.radians(MAX_LOOK_UP_DEG)))
    k = int(np.argmax(np.where(admissible, upright, -np.inf))) if admissible.any() else -1
    if k < 0:
        k = int(np.argmax(upright))
    axis = _AXES[k].copy()
    off = math.degrees(math.acos(min(1.0, float(upright[k]) / norm)))
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, float(elevation[k])))))
    name = _AXIS_NAMES[k]
    return axis, (
        f"world {name} (the cameras' mean -y_c {off:.0f} deg from it, "
        f"their mean line of sight {abs(pitch):.0f} deg {'below' if pitch <= 0 else 'above'} its horizon)"
    )


def estimate_up(T_world_cam: ArrayLike) -> tuple[F64, str]:
    """The world's up (a world axis, unit vector) from camera poses, and a line saying why.

    World frames of recordings have one vertical axis (motion capture: z or y up; vico: z up),
    but which one, and its sign, the camera path has to tell. A hand-held or head-mounted
    camera keeps its image upright: the mean of its ``-y_c`` (optical y points down in the
    image) leans toward the up, though tilted by the camera's pitch (40 to 50 deg for a
    camera looking down at a desk, enough to be nearer a horizontal axis than the up). So the
    up is the signed axis nearest the mean ``-y_c`` among those over whose horizon the mean
    line of sight ``z_c`` rises by at most :data:`MAX_LOOK_UP_DEG` (people look level or
    down at a robot; any axis if none qualifies). When the y axes average out (mean shorter
    than 0.2), world +z is assumed. A frame without a vertical axis needs its up given
    (:func:`choose_robot_base`'s ``up``)."""
    return _estimate_up(_poses(T_world_cam))


def _horizontal(v: F64, up: F64) -> F64:
    """``v`` without its component along ``up``."""
    return v - float(v @ up) * up


def _some_horizontal(up: F64) -> F64:
    """A unit vector perpendicular to ``up``: the world axis least along it, made horizontal."""
    axis = np.zeros(3)
    axis[int(np.argmin(np.abs(up)))] = 1.0
    return _unit(_horizontal(axis, up))


def _base_from_shoulder(shoulder: F64, up: F64, cameras: F64, gaze: F64, robot: KukaLWR4) -> F64:
    """``T_world_base`` with its z axis along ``up``, its front (``-x``) turned toward the median
    camera position ``cameras`` (or, right above or below the shoulder, against the mean line of
    sight ``gaze``), placed so that its shoulder lands on ``shoulder``."""
    front = _horizontal(cameras - shoulder, up)
    if np.linalg.norm(front) < 1e-6:
        front = -_horizontal(gaze, up)
    front = _unit(front) if np.linalg.norm(front) >= 1e-6 else _some_horizontal(up)
    x = -front
    R = np.column_stack([x, np.cross(up, x), up])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = shoulder - R @ robot.shoulder
    return T


class _Geometry:
    """The task points, lines of sight and limits of the evaluated poses, in a search frame:
    axes ``Q`` (columns: mean line of sight made horizontal, its left, up; world frame) about
    ``centre`` (world frame), the coordinate-wise median of the task points in those axes."""

    def __init__(self, T: F64, config: ControlConfig, r_min: float, up: F64) -> None:
        R = T[:, :3, :3]
        p = T[:, :3, 3]
        x_d = p + config.h * R[:, :, 1] + config.d * R[:, :, 2]
        z_c = R[:, :, 2]
        e1 = _horizontal(z_c.mean(axis=0), up)
        e1 = _unit(e1) if np.linalg.norm(e1) >= 1e-6 else _some_horizontal(up)
        self.Q = np.column_stack([e1, np.cross(up, e1), up])
        local = x_d @ self.Q
        median = np.median(local, axis=0)
        self.centre = self.Q @ median
        self.cameras = self.Q @ np.median(p @ self.Q, axis=0)  # median camera position (world)
        self.gaze = z_c.mean(axis=0)  # mean line of sight (world)
        self.radius = config.sphere_radius
        self.r_min = r_min
        self._set(local - median, z_c @ self.Q)
        # the preferred shoulder: the middle of the reachable shell along the mean line of sight
        look = self.Z.mean(axis=0)
        norm = float(np.linalg.norm(look))
        middle = 0.5 * (self.radius + r_min)
        self.preferred = middle * look / norm if norm > 0.1 else np.zeros(3)

    def _set(self, X: F64, Z: F64) -> None:
        self.X = X  # task points, search frame [m]
        self.Z = Z  # lines of sight, search frame
        self.front = np.einsum("ij,ij->i", Z, X)  # z_c . x_d
        self.x2 = np.einsum("ij,ij->i", X, X)

    def rows(self, index: NDArray[np.int64]) -> _Geometry:
        """The same search frame and limits for the poses ``index`` only."""
        other = object.__new__(_Geometry)
        other.__dict__.update(self.__dict__)
        other._set(self.X[index], self.Z[index])
        return other

    def _chunks(self, S: F64) -> list[slice]:
        step = max(1, _CHUNK_ELEMENTS // max(1, len(self.X)))
        return [slice(i, i + step) for i in range(0, len(S), step)]

    def _feasible(self, S: F64) -> tuple[F64, NDArray[np.bool_]]:
        """``|x_d - s|^2`` (m, K) [m^2] and the feasibility mask (m, K) for shoulders ``S``
        (K, 3): inside the sphere, beyond the folded arm, the line of sight toward ``s``."""
        d2 = self.X @ (-2.0 * S.T)
        d2 += self.x2[:, None]
        d2 += np.einsum("ij,ij->i", S, S)[None, :]
        ok = d2 <= self.radius * self.radius
        ok &= d2 >= self.r_min * self.r_min
        ahead = self.Z @ S.T  # z_c . s, to exceed z_c . x_d
        ok &= ahead > self.front[:, None]
        return d2, ok

    def counts(self, S: F64) -> NDArray[np.int64]:
        """Feasible poses of each candidate shoulder ``S`` (K, 3), search frame."""
        out = np.empty(len(S), dtype=np.int64)
        for sl in self._chunks(S):
            out[sl] = np.count_nonzero(self._feasible(S[sl])[1], axis=0)
        return out

    def scores(self, S: F64, count: int) -> F64:
        """The median, over the ``count`` feasible poses of each candidate (all have ``count``),
        of the task point's margin in the reachable shell ``min(R - dist, dist - r_min)`` [m]:
        the largest keeps the task points in the middle, away from full stretch and folding."""
        m = len(self.X)
        lo = m - count + (count - 1) // 2
        hi = m - count + count // 2
        out = np.empty(len(S))
        for sl in self._chunks(S):
            d2, ok = self._feasible(S[sl])
            dist = np.sqrt(np.maximum(d2, 0.0))
            margin = np.where(ok, np.minimum(self.radius - dist, dist - self.r_min), -np.inf)
            part = np.partition(margin, (lo, hi), axis=0)
            out[sl] = 0.5 * (part[lo] + part[hi])
        return out

    def best(self, S: F64) -> tuple[int, int]:
        """Index of the best candidate of ``S`` and its count: most feasible poses; among
        those, the :meth:`scores` within :data:`_SCORE_TOLERANCE` of the largest; among those,
        the nearest to :attr:`preferred`; then the first."""
        counts = self.counts(S)
        top = int(counts.max())
        tied = np.flatnonzero(counts == top)
        if top == 0 or len(tied) == 1:
            return int(tied[0]), top
        score = self.scores(S[tied], top)
        tied = tied[score >= score.max() - _SCORE_TOLERANCE]
        offset = S[tied] - self.preferred
        order = np.lexsort((tied, np.einsum("ij,ij->i", offset, offset)))
        return int(tied[order[0]]), top


def _grid(centre: F64, step: float, half: int, ball: bool = False) -> F64:
    """Points ``centre + step * (i, j, k)``, ``i, j, k`` in ``-half..half`` (C order); with
    ``ball``, only those with ``i^2 + j^2 + k^2 <= half^2``."""
    r = np.arange(-half, half + 1, dtype=np.int64)
    g = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    if ball:
        g = g[np.einsum("ij,ij->i", g, g) <= half * half]
    return centre + step * g.astype(np.float64)


def _evenly(n: int, at_most: int) -> NDArray[np.int64]:
    if n <= at_most:
        return np.arange(n, dtype=np.int64)
    return np.unique(np.round(np.linspace(0.0, n - 1.0, at_most)).astype(np.int64))


def _evaluate(
    T: F64,
    T_world_base: F64,
    config: ControlConfig,
    robot: KukaLWR4,
    r_min: float,
    up_source: str,
    poses_used: int,
    source: str,
) -> Placement:
    """The :class:`Placement` of the base ``T_world_base`` for all camera poses ``T``."""
    shoulder = T_world_base[:3, :3] @ robot.shoulder + T_world_base[:3, 3]
    R = T[:, :3, :3]
    x_d = T[:, :3, 3] + config.h * R[:, :, 1] + config.d * R[:, :, 2]
    rel = x_d - shoulder
    dist = np.sqrt(np.einsum("ij,ij->i", rel, rel))
    ok = (dist <= config.sphere_radius) & (dist >= r_min)
    ok &= np.einsum("ij,ij->i", R[:, :, 2], -rel) > 0.0
    centre = (float(shoulder[0]), float(shoulder[1]), float(shoulder[2]))
    sphere = TaskLimitSphere(centre, config.sphere_radius)
    codes = sphere.resolve_many(T, config.h, config.d)[4]
    n = len(T)
    return Placement(
        T_world_base=T_world_base,
        shoulder_m=shoulder,
        up=T_world_base[:3, 2].copy(),
        up_source=up_source,
        feasible_share=float(ok.sum()) / n,
        sphere_share=float((codes == STATE_CODES[TaskState.FEASIBLE]).sum()) / n,
        median_margin_m=float(np.median(config.sphere_radius - dist[ok])) if ok.any() else math.nan,
        median_distance_m=float(np.median(dist[ok])) if ok.any() else math.nan,
        poses_used=poses_used,
        poses_total=n,
        source=source,
    )


def _defaults(
    config: ControlConfig | None, robot: KukaLWR4 | None
) -> tuple[ControlConfig, KukaLWR4]:
    config = ControlConfig() if config is None else config
    robot = KukaLWR4(tool_offset=config.tool_offset) if robot is None else robot
    return config, robot


def placement_at(
    T_world_cam: ArrayLike,
    T_world_base: ArrayLike,
    config: ControlConfig | None = None,
    robot: KukaLWR4 | None = None,
    source: str = "given",
) -> Placement:
    """How the camera poses ``T_world_cam`` (N, 4, 4) suit a given base ``T_world_base`` (4x4):
    the shares and margins of :class:`Placement` by the rule of the module docstring."""
    T = _poses(T_world_cam)
    base = _rigid(T_world_base, "robot base pose")
    config, robot = _defaults(config, robot)
    up_source = f"the {source} base's z axis"
    return _evaluate(T, base, config, robot, folded_reach(robot), up_source, len(T), source)


def choose_robot_base(
    T_world_cam: ArrayLike,
    config: ControlConfig | None = None,
    robot: KukaLWR4 | None = None,
    *,
    up: ArrayLike | None = None,
    scene: SceneSpec | None = None,
    max_poses: int = MAX_POSES,
) -> Placement:
    """The base pose that makes the task feasible for the largest share of the camera poses
    ``T_world_cam`` (N, 4, 4, world frame of the log, metres).

    Deterministic (no random numbers): at most ``max_poses`` poses evenly spaced along the
    stream are evaluated; the shoulder ``s`` is searched on a grid of ``radius / 8`` steps up to
    one sphere radius from the coordinate-wise median of the task points (in axes made of the
    up and the mean line of sight; on at most 500 of the poses), then four times on a grid of
    +-1 step about the best point, the step halved each time (0.8 cm at the end). Each
    candidate is ranked by its count of feasible poses, then, among equal counts, by the
    median of its task points' margin inside the reachable shell
    ``min(R - |x_d - s|, |x_d - s| - r_min)`` (the arm neither stretched nor folded; margins
    within 1 cm of the best are equal), then by its nearness to the preferred shoulder: the
    middle of that shell, ``(R + r_min) / 2`` from the median task point along the mean line of
    sight (the robot ahead of the person's gaze). The base's z axis is ``up`` (default:
    :func:`estimate_up`), its front faces the median camera position. With a synthetic
    ``scene``, bases inside its table (:func:`check_robot_base`; the base origin taken
    ``robot.shoulder[2]`` below the shoulder along ``up``) are left out. The returned
    shares and margins are over all the poses. No base making any pose feasible raises
    :class:`ControlError`.
    """
    T = _poses(T_world_cam)
    config, robot = _defaults(config, robot)
    if up is None:
        up_vec, up_source = _estimate_up(T)
    else:
        up_vec = np.asarray(up, dtype=np.float64).reshape(3)
        if not (np.isfinite(up_vec).all() and np.linalg.norm(up_vec) > 1e-9):
            msg = f"robot placement: up must be a non-zero finite vector, got {up_vec.tolist()}"
            raise ControlError(msg)
        up_vec, up_source = _unit(up_vec), "given"
    if max_poses < 1:
        msg = f"robot placement: max_poses must be at least 1, got {max_poses}"
        raise ControlError(msg)
    used = T[_evenly(len(T), max_poses)]
    r_min = folded_reach(robot)
    geometry = _Geometry(used, config, r_min, up_vec)
    lift = float(robot.shoulder[2])  # the shoulder above the base origin, along up [m]

    def allowed(S: F64) -> F64:
        """The candidate shoulders ``S`` (search frame) whose base is not inside the table."""
        if scene is None:
            return S
        t, floor = scene.table, scene.room.floor_z
        base = geometry.centre + S @ geometry.Q.T - lift * up_vec
        inside = (t.x[0] < base[:, 0]) & (base[:, 0] < t.x[1])
        inside &= (t.y[0] < base[:, 1]) & (base[:, 1] < t.y[1])
        inside &= (floor < base[:, 2]) & (base[:, 2] < t.top_z)
        return S[~inside]

    step = config.sphere_radius / _COARSE_STEPS
    grid = allowed(_grid(np.zeros(3), step, _COARSE_STEPS, ball=True))
    count = 0
    if len(grid):
        index, count = geometry.rows(_evenly(len(used), _COARSE_POSES)).best(grid)
        best = grid[index]
        for _ in range(_REFINEMENTS):
            step /= _REFINE_DIVISIONS
            grid = allowed(_grid(best, step, _REFINE_DIVISIONS))
            index, count = geometry.best(grid)
            best = grid[index]
    if count == 0:
        msg = f"robot placement: no robot base makes the task feasible for any of the {len(T)} camera poses"
        raise ControlError(msg)
    shoulder = geometry.centre + geometry.Q @ best
    base = _base_from_shoulder(shoulder, up_vec, geometry.cameras, geometry.gaze, robot)
    return _evaluate(T, base, config, robot, r_min, up_source, len(used), "auto")
