"""Calibration files: the camera-IMU extrinsics ``T_cam_imu`` as YAML.

Accepted layouts (the first that matches):

```yaml
T_cam_imu: [[r11, r12, r13, tx], [...], [...], [0, 0, 0, 1]]   # vico, and Kalibr's camchain-imucam.yaml (under cam0)
translation: [tx, ty, tz]                                        # or a translation and a quaternion
quaternion_xyzw: [qx, qy, qz, qw]
```

``T_cam_imu`` maps points of the IMU frame into the camera frame.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from .errors import DataError, LogError
from .fileio import atomic_write_text, read_text
from .geometry import pose_from_pq

__all__ = ["check_rigid", "load_T_cam_imu", "save_T_cam_imu"]


def check_rigid(T: Any, what: str) -> NDArray[np.float64]:
    """``T`` as a 4x4 float array, or a :class:`DataError` if it is not a rigid transform."""
    try:
        m = np.asarray(T, dtype=float)
    except (TypeError, ValueError):
        msg = f"{what} is not a 4x4 matrix of numbers"
        raise DataError(msg) from None
    if m.shape != (4, 4) or not np.isfinite(m).all():
        msg = f"{what} is not a finite 4x4 matrix"
        raise DataError(msg)
    R = m[:3, :3]
    if (
        not np.allclose(m[3], [0, 0, 0, 1])
        or not np.allclose(R.T @ R, np.eye(3), atol=1e-6)
        or np.linalg.det(R) < 0
    ):
        msg = f"{what} is not a rigid transform (its rotation part is not orthonormal)"
        raise DataError(msg)
    return m


def _from_mapping(data: Any) -> Any:
    if not isinstance(data, dict):
        return None
    if "T_cam_imu" in data:
        return data["T_cam_imu"]
    if "translation" in data and "quaternion_xyzw" in data:
        q = np.asarray(data["quaternion_xyzw"], dtype=float).reshape(4)
        norm = float(np.linalg.norm(q))
        if not np.isfinite(norm) or abs(norm - 1.0) > 1e-3:
            msg = f"quaternion_xyzw {q.tolist()} is not a unit quaternion"
            raise DataError(msg)
        return pose_from_pq(np.asarray(data["translation"], dtype=float).reshape(3), q / norm)
    for value in data.values():  # Kalibr: cam0: {T_cam_imu: ...}
        found = _from_mapping(value)
        if found is not None:
            return found
    return None


def load_T_cam_imu(path: str | Path) -> NDArray[np.float64]:
    """Read ``T_cam_imu`` from a YAML file; any problem is a :class:`LogError` naming the file."""
    path = Path(path)
    text = read_text(path)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        msg = f"{path}: not valid YAML ({str(exc).splitlines()[0]})"
        raise LogError(msg) from None
    try:
        found = _from_mapping(data)
        if found is None:
            msg = "no T_cam_imu (a 4x4 matrix) and no translation + quaternion_xyzw"
            raise DataError(msg)
        return check_rigid(found, "T_cam_imu")
    except (DataError, TypeError, ValueError) as exc:
        msg = f"{path}: {exc}"
        raise LogError(msg) from None


def save_T_cam_imu(path: str | Path, T_cam_imu: Any) -> None:
    """Write ``T_cam_imu`` as vico's YAML layout (atomically)."""
    T = check_rigid(T_cam_imu, "T_cam_imu")
    atomic_write_text(path, yaml.safe_dump({"T_cam_imu": T.tolist()}, default_flow_style=None))
