"""A transform tree like ROS tf2, for reading recordings: static edges (``/tf_static``) and
time-stamped dynamic edges (``/tf``), with lookups between any two connected frames.

Conventions (those of tf2):

* an edge ``parent -> child`` holds ``T_parent_child``, the 4x4 rigid transform that maps points
  in the child frame into the parent frame (``p_parent = T @ p_child``); a
  ``geometry_msgs/TransformStamped`` gives it with ``header.frame_id`` the parent,
  ``child_frame_id`` the child, and its translation and rotation quaternion ``(x, y, z, w)``;
* :meth:`TransformTree.lookup` ``(target, source)`` gives ``T_target_source``
  (``p_target = T @ p_source``);
* frame ids are compared without a leading ``/`` (tf2 strips it: ``/camera_link`` is
  ``camera_link``).

Differences from tf2, on purpose:

* a child with two different parents is an error naming the child and both parents (tf2 warns and
  takes the latest parent). The static tree of a recording must be consistent, and a frame that
  hops between parents makes every lookup through it depend on message order;
* one edge is either static or dynamic, never both (an error too);
* a cycle (a frame becoming its own ancestor) is an error when the edge is added;
* a lookup outside the span of an edge's samples is allowed by up to ``tolerance_ns`` (the nearest
  sample is held), beyond that it is an error; tf2 allows no extrapolation.

A static edge added again with the same parent replaces its transform (tf2 does the same: a
latched ``/tf_static`` republished with a new calibration wins). A dynamic sample added again at
the same stamp replaces the older one; samples may come in any order.

Errors are :class:`~vico.datasets.errors.LogError` naming both frames and what is missing;
a malformed transform matrix is a :class:`~vico.datasets.errors.DataError`.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vico.datasets.errors import DataError, LogError
from vico.datasets.geometry import invert_pose, pose_from_pq, pose_to_pq, quat_slerp
from vico.datasets.rosmsg import pose_records

__all__ = ["TransformTree", "normalize_frame_id"]

F64 = NDArray[np.float64]

_TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"


def normalize_frame_id(frame_id: str) -> str:
    """A frame id as tf2 compares it: without its leading ``/`` (``"/map"`` is ``"map"``)."""
    return str(frame_id).lstrip("/")


def _check_T(T: ArrayLike, parent: str, child: str) -> F64:
    m = np.array(T, dtype=np.float64, copy=True)
    if m.shape != (4, 4):
        msg = f"transform {parent} -> {child}: expected a 4x4 matrix, got shape {m.shape}"
        raise DataError(msg)
    if not np.all(np.isfinite(m)):
        msg = f"transform {parent} -> {child}: non-finite entries"
        raise DataError(msg)
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        msg = f"transform {parent} -> {child}: last row is {m[3].tolist()}, not [0, 0, 0, 1]"
        raise DataError(msg)
    R = m[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0.0:
        msg = f"transform {parent} -> {child}: the rotation block is not a rotation"
        raise DataError(msg)
    return m


@dataclass
class _DynamicEdge:
    """The samples of one dynamic edge, sorted by stamp."""

    stamps: list[int] = field(default_factory=list)
    positions: list[F64] = field(default_factory=list)
    quats: list[F64] = field(default_factory=list)

    def add(self, stamp_ns: int, T: F64) -> None:
        p, q = pose_to_pq(T)
        i = bisect.bisect_left(self.stamps, stamp_ns)
        if i < len(self.stamps) and self.stamps[i] == stamp_ns:
            self.positions[i] = p
            self.quats[i] = q
            return
        self.stamps.insert(i, stamp_ns)
        self.positions.insert(i, p)
        self.quats.insert(i, q)

    def span(self) -> tuple[int, int]:
        return self.stamps[0], self.stamps[-1]

    def at(self, stamp_ns: int, tolerance_ns: int) -> F64 | None:
        """``T_parent_child`` at ``stamp_ns``, or None when outside the span by more than the tolerance."""
        first, last = self.span()
        if stamp_ns <= first:
            return self._sample(0) if first - stamp_ns <= tolerance_ns else None
        if stamp_ns >= last:
            return self._sample(-1) if stamp_ns - last <= tolerance_ns else None
        i = bisect.bisect_right(self.stamps, stamp_ns)  # stamps[i - 1] <= stamp < stamps[i]
        t0, t1 = self.stamps[i - 1], self.stamps[i]
        if stamp_ns == t0:
            return self._sample(i - 1)
        f = (stamp_ns - t0) / (t1 - t0)
        p = (1.0 - f) * self.positions[i - 1] + f * self.positions[i]
        q = quat_slerp(self.quats[i - 1][None], self.quats[i][None], np.array([f]))[0]
        return pose_from_pq(p, q)

    def _sample(self, i: int) -> F64:
        return pose_from_pq(self.positions[i], self.quats[i])


class TransformTree:
    """Static and dynamic transforms between frames, looked up like tf2's ``lookupTransform``.

    ``tolerance_ns`` is how far outside the span of a dynamic edge's samples a lookup may be
    (the nearest sample is then held); 0, the default, allows none.
    """

    def __init__(self, tolerance_ns: int = 0) -> None:
        if tolerance_ns < 0:
            msg = f"tolerance_ns must be >= 0, got {tolerance_ns}"
            raise DataError(msg)
        self.tolerance_ns = int(tolerance_ns)
        self._parent: dict[str, str] = {}  # child -> parent
        self._static: dict[str, F64] = {}  # child -> T_parent_child
        self._dynamic: dict[str, _DynamicEdge] = {}  # child -> samples of T_parent_child
        self._frames: set[str] = set()

    # ----------------------------------------------------------------------------- building

    def add_static(self, parent: str, child: str, T: ArrayLike) -> None:
        """Add (or replace) the static edge ``parent -> child`` with ``T_parent_child``."""
        m = _check_T(T, normalize_frame_id(parent), normalize_frame_id(child))
        parent, child = self._link(parent, child, static=True)
        self._static[child] = m

    def add(self, parent: str, child: str, stamp_ns: int, T: ArrayLike) -> None:
        """Add a sample ``T_parent_child`` at ``stamp_ns`` [ns] to the dynamic edge ``parent -> child``."""
        m = _check_T(T, normalize_frame_id(parent), normalize_frame_id(child))
        parent, child = self._link(parent, child, static=False)
        self._dynamic.setdefault(child, _DynamicEdge()).add(int(stamp_ns), m)

    def add_message(self, msg: Any, static: bool) -> None:
        """Add a decoded ``geometry_msgs/TransformStamped`` (any decoder: ROS 2 ``sec/nanosec`` or
        ROS 1 ``secs/nsecs`` stamps), or every transform of a ``tf2_msgs/TFMessage`` (an object
        with ``transforms``). ``static`` says whether it came from ``/tf_static`` (the stamp is
        then ignored) or from ``/tf``."""
        if hasattr(msg, "transforms"):
            for t in msg.transforms:
                self.add_message(t, static)
            return
        (rec,) = pose_records(_TRANSFORM_STAMPED, msg)
        if static:
            self.add_static(rec.parent, rec.child, rec.T)
        else:
            self.add(rec.parent, rec.child, rec.stamp_ns, rec.T)

    def add_messages(self, msgs: Iterable[Any], static: bool) -> None:
        """:meth:`add_message` of each message."""
        for msg in msgs:
            self.add_message(msg, static)

    def _link(self, parent: str, child: str, static: bool) -> tuple[str, str]:
        parent = normalize_frame_id(parent)
        child = normalize_frame_id(child)
        if not parent or not child:
            msg = f"transform {parent or '(empty)'} -> {child or '(empty)'}: empty frame id"
            raise LogError(msg)
        if parent == child:
            msg = f"transform {parent} -> {child}: a frame cannot be its own parent"
            raise LogError(msg)
        old = self._parent.get(child)
        if old is not None and old != parent:
            msg = (
                f"frame {child} has two parents: {old} and {parent} "
                "(a tf tree gives each frame one parent)"
            )
            raise LogError(msg)
        if old is None:
            chain = self._ancestors(parent)
            if child in chain:
                loop = " -> ".join(reversed(chain[: chain.index(child) + 1]))
                msg = f"transform {parent} -> {child} would close a cycle: {loop} -> {child}"
                raise LogError(msg)
        if static and child in self._dynamic:
            msg = f"transform {parent} -> {child} is on /tf already: an edge is static or dynamic, not both"
            raise LogError(msg)
        if not static and child in self._static:
            msg = f"transform {parent} -> {child} is on /tf_static already: an edge is static or dynamic, not both"
            raise LogError(msg)
        self._parent[child] = parent
        self._frames.update((parent, child))
        return parent, child

    # ----------------------------------------------------------------------------- queries

    def frames(self) -> list[str]:
        """Every frame id the tree knows, sorted."""
        return sorted(self._frames)

    def parent(self, frame: str) -> str | None:
        """The parent of ``frame``, None for a root (or an unknown frame)."""
        return self._parent.get(normalize_frame_id(frame))

    def is_static(self, child: str) -> bool:
        """Whether the edge into ``child`` is static (False for a dynamic edge or a root)."""
        return normalize_frame_id(child) in self._static

    def span(self, child: str) -> tuple[int, int] | None:
        """First and last stamp [ns] of the dynamic edge into ``child``, None if not dynamic."""
        edge = self._dynamic.get(normalize_frame_id(child))
        return edge.span() if edge is not None else None

    def can_transform(self, target: str, source: str, stamp_ns: int | None = None) -> bool:
        """Whether :meth:`lookup` ``(target, source, stamp_ns)`` would succeed."""
        try:
            self.lookup(target, source, stamp_ns)
        except LogError:
            return False
        return True

    def lookup(
        self,
        target: str,
        source: str,
        stamp_ns: int | None = None,
        tolerance_ns: int | None = None,
    ) -> F64:
        """``T_target_source`` (``p_target = T @ p_source``) at ``stamp_ns`` [ns].

        The path runs from ``source`` up to the common ancestor and down to ``target``. Dynamic
        edges are interpolated (linear in translation, slerp in rotation) between their two
        nearest samples; ``stamp_ns=None`` means the latest time at which every dynamic edge of
        the path has data (tf2's time 0). ``tolerance_ns`` overrides the tree's tolerance.
        """
        target = normalize_frame_id(target)
        source = normalize_frame_id(source)
        tol = self.tolerance_ns if tolerance_ns is None else int(tolerance_ns)
        what = f"no transform from {source} to {target}"
        missing = [f for f in dict.fromkeys((source, target)) if f not in self._frames]
        if missing:
            names = " and ".join(repr(f) for f in missing)
            noun = "frames" if len(missing) > 1 else "frame"
            raise LogError(f"{what}: the tree has no {noun} {names} ({self._frames_text()})")
        up_source = self._ancestors(source)
        up_target = self._ancestors(target)
        in_target = set(up_target)
        common = next((f for f in up_source if f in in_target), None)
        if common is None:
            msg = (
                f"{what}: they are in different trees (the root of {source} is "
                f"{up_source[-1]}, the root of {target} is {up_target[-1]}) ({self._frames_text()})"
            )
            raise LogError(msg)
        path_source = up_source[: up_source.index(common)]  # children whose edges lead to common
        path_target = up_target[: up_target.index(common)]
        edges = path_source + path_target
        if stamp_ns is None:
            lasts = [self._dynamic[c].span()[1] for c in edges if c in self._dynamic]
            stamp_ns = min(lasts) if lasts else 0
        T_common_source = self._compose(path_source, int(stamp_ns), tol, what)
        T_common_target = self._compose(path_target, int(stamp_ns), tol, what)
        return invert_pose(T_common_target) @ T_common_source

    # ----------------------------------------------------------------------------- internals

    def _ancestors(self, frame: str) -> list[str]:
        """``[frame, parent, grandparent, ..., root]``."""
        chain = [frame]
        while chain[-1] in self._parent:
            chain.append(self._parent[chain[-1]])
        return chain

    def _compose(self, children: list[str], stamp_ns: int, tol: int, what: str) -> F64:
        """``T_top_bottom`` of the edges into ``children`` (bottom first, each one's parent next)."""
        T = np.eye(4)
        for child in children:
            edge = self._edge(child, stamp_ns, tol)
            if edge is None:
                first, last = self._dynamic[child].span()
                msg = (
                    f"{what} at {stamp_ns} ns: the edge {self._parent[child]} -> {child} "
                    f"has samples from {first} to {last} ns only (tolerance {tol} ns)"
                )
                raise LogError(msg)
            T = edge @ T
        return T

    def _edge(self, child: str, stamp_ns: int, tol: int) -> F64 | None:
        static = self._static.get(child)
        if static is not None:
            return static
        return self._dynamic[child].at(stamp_ns, tol)

    def _frames_text(self) -> str:
        return "frames: " + (", ".join(self.frames()) or "none")
