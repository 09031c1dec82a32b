"""Calibration files: the camera-IMU extrinsics ``T_cam_imu`` and the camera intrinsics, as YAML.

``T_cam_imu``: the accepted layouts (the first that matches):

```yaml
T_cam_imu: [[r11, r12, r13, tx], [...], [...], [0, 0, 0, 1]]   # vico, and Kalibr's camchain-imucam.yaml (under cam0)
translation: [tx, ty, tz]                                        # or a translation and a quaternion
quaternion_xyzw: [qx, qy, qz, qw]
```

``T_cam_imu`` maps points of the IMU frame into the camera frame.

IMU noise (:func:`load_imu_noise`): Kalibr's ``imu.yaml`` (its Allan-deviation parameters,
continuous time), or the same four values under vico's names:

```yaml
gyroscope_noise_density: 1.6968e-04      # [rad/s/sqrt(Hz)]   or gyro_noise_density
gyroscope_random_walk: 1.9393e-05        # [rad/s^2/sqrt(Hz)] or gyro_random_walk
accelerometer_noise_density: 2.0000e-3   # [m/s^2/sqrt(Hz)]   or accel_noise_density
accelerometer_random_walk: 3.0000e-3     # [m/s^3/sqrt(Hz)]   or accel_random_walk
update_rate: 200.0                       # ignored (the stamps give the rate)
```

Intrinsics (:func:`load_intrinsics`): a preset name (``freiburg1``, ``freiburg2``,
``freiburg3``: the calibrations published with the TUM RGB-D benchmark, for 640x480 images,
scaled to other image sizes), or a YAML file in either layout:

```yaml
image_width: 640                 # ROS camera_info YAML, as camera_calibration writes it
image_height: 480
camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
```

```yaml
width: 640                       # flat: distortion_model (default plumb_bob) and distortion optional
height: 480
fx: 517.3
fy: 516.5
cx: 318.6
cy: 255.3
distortion: [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]
```
"""

from __future__ import annotations

import contextlib
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from .errors import DataError, LogError
from .fileio import atomic_write_text, read_text
from .geometry import pose_from_pq
from .types import CameraIntrinsics
from .yaml12 import YAML_ERRORS, load_yaml

__all__ = [
    "IMU_NOISE_KEYS",
    "INTRINSICS_PRESETS",
    "KINECT_READOUT_S",
    "PRESET_SIZE",
    "ROS_DEFAULT_INTRINSICS",
    "check_rigid",
    "fit_intrinsics",
    "is_intrinsics_preset",
    "load_T_cam_imu",
    "load_imu_noise",
    "load_intrinsics",
    "preset_intrinsics",
    "save_T_cam_imu",
]

#: Image size of the preset calibrations (the Kinect's colour camera) [px].
PRESET_SIZE = (640, 480)

#: Readout time of the colour camera of a Kinect v1 / Asus Xtion at 640 x 480 and 30 Hz [s]:
#: the readout Kerl, Stueckler and Cremers (ICCV 2015, "Dense continuous-time tracking and
#: mapping with rolling shutter RGB-D cameras", from the group behind the TUM RGB-D
#: benchmark) give the rolling-shutter RGB-D camera of their simulated sequences, a little
#: under the 33 ms frame period.
KINECT_READOUT_S = 0.028

#: Colour-camera calibrations published with the TUM RGB-D benchmark, for 640x480 images.
INTRINSICS_PRESETS: dict[str, CameraIntrinsics] = {
    "freiburg1": CameraIntrinsics(
        640,
        480,
        517.3,
        516.5,
        318.6,
        255.3,
        "plumb_bob",
        (0.2624, -0.9531, -0.0054, 0.0026, 1.1633),
    ),
    "freiburg2": CameraIntrinsics(
        640,
        480,
        520.9,
        521.0,
        325.1,
        249.7,
        "plumb_bob",
        (0.2312, -0.7849, -0.0033, -0.0001, 0.9172),
    ),
    "freiburg3": CameraIntrinsics(640, 480, 535.4, 539.2, 320.1, 247.6, "plumb_bob", ()),
}

#: The ROS default the TUM benchmark recommends when the camera is unknown (640x480 images).
ROS_DEFAULT_INTRINSICS = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5, "plumb_bob", ())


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


def _from_mapping(data: Any, key: str = "T_cam_imu") -> Any:
    if not isinstance(data, dict):
        return None
    if key in data:
        return data[key]
    if "translation" in data and "quaternion_xyzw" in data:
        q = np.asarray(data["quaternion_xyzw"], dtype=float).reshape(4)
        norm = float(np.linalg.norm(q))
        if not np.isfinite(norm) or abs(norm - 1.0) > 1e-3:
            msg = f"quaternion_xyzw {q.tolist()} is not a unit quaternion"
            raise DataError(msg)
        return pose_from_pq(np.asarray(data["translation"], dtype=float).reshape(3), q / norm)
    for value in data.values():  # Kalibr: cam0: {T_cam_imu: ...}
        found = _from_mapping(value, key)
        if found is not None:
            return found
    return None


def _read_yaml(path: Path) -> Any:
    """The YAML document of ``path``; unreadable or invalid YAML is a :class:`LogError` naming it."""
    text = read_text(path)
    try:
        return load_yaml(text)
    except YAML_ERRORS as exc:
        msg = f"{path}: not valid YAML ({str(exc).splitlines()[0]})"
        raise LogError(msg) from None


def load_transform(path: str | Path, key: str) -> NDArray[np.float64]:
    """Read the rigid transform ``key`` (a 4x4 matrix, or ``translation`` + ``quaternion_xyzw``,
    possibly nested one level as Kalibr writes) from a YAML file; any problem is a
    :class:`LogError` naming the file."""
    path = Path(path)
    if not path.is_file():
        msg = f"{path}: no such file ({key} YAML)"
        raise LogError(msg)
    data = _read_yaml(path)
    try:
        found = _from_mapping(data, key)
        if found is None:
            msg = f"no {key} (a 4x4 matrix) and no translation + quaternion_xyzw"
            raise DataError(msg)
        return check_rigid(found, key)
    except (DataError, TypeError, ValueError) as exc:
        msg = f"{path}: {exc}"
        raise LogError(msg) from None


def load_T_cam_imu(path: str | Path) -> NDArray[np.float64]:
    """Read ``T_cam_imu`` from a YAML file; any problem is a :class:`LogError` naming the file."""
    return load_transform(path, "T_cam_imu")


#: vico's IMU noise names and Kalibr's ``imu.yaml`` names for the same parameters
IMU_NOISE_KEYS = {
    "gyro_noise_density": "gyroscope_noise_density",
    "gyro_random_walk": "gyroscope_random_walk",
    "accel_noise_density": "accelerometer_noise_density",
    "accel_random_walk": "accelerometer_random_walk",
}


def load_imu_noise(path: str | Path) -> dict[str, float]:
    """The IMU's white-noise densities and bias random walks from a YAML file (Kalibr's
    ``imu.yaml`` names or vico's, possibly nested one level as in Kalibr's ``imu0:``), keyed by
    vico's names; any problem is a :class:`LogError` naming the file and the key."""
    path = Path(path)
    if not path.is_file():
        msg = f"{path}: no such file (IMU noise YAML)"
        raise LogError(msg)
    data = _read_yaml(path)
    if isinstance(data, dict) and len(data) == 1:
        (inner,) = data.values()
        if isinstance(inner, dict) and any(k in inner for k in IMU_NOISE_KEYS.values()):
            data = inner
    if not isinstance(data, dict):
        msg = f"{path}: an IMU noise file is a mapping of {', '.join(IMU_NOISE_KEYS.values())}"
        raise LogError(msg)
    out: dict[str, float] = {}
    for name, kalibr in IMU_NOISE_KEYS.items():
        given = [k for k in (kalibr, name) if k in data]
        if not given:
            msg = f"{path}: no {kalibr} (or {name})"
            raise LogError(msg)
        if len(given) > 1:
            msg = f"{path}: both {kalibr} and {name} are given; keep one"
            raise LogError(msg)
        value = data[given[0]]
        if isinstance(value, str):  # YAML 1.1 reads 1e-4 (no dot) as text
            with contextlib.suppress(ValueError):
                value = float(value)
        if isinstance(value, bool) or not isinstance(value, int | float):
            msg = f"{path}: {given[0]} must be a number, got {value!r}"
            raise LogError(msg)
        if not (math.isfinite(value) and value > 0):
            msg = f"{path}: {given[0]} must be a positive number, got {value!r}"
            raise LogError(msg)
        out[name] = float(value)
    return out


def save_T_cam_imu(path: str | Path, T_cam_imu: Any) -> None:
    """Write ``T_cam_imu`` as vico's YAML layout (atomically)."""
    T = check_rigid(T_cam_imu, "T_cam_imu")
    atomic_write_text(path, yaml.safe_dump({"T_cam_imu": T.tolist()}, default_flow_style=None))


# ----------------------------------------------------------------------------- intrinsics


def is_intrinsics_preset(spec: str | Path) -> bool:
    """Whether ``spec`` names a preset (``freiburg1``, ...) rather than a file."""
    return isinstance(spec, str) and spec.strip().lower() in INTRINSICS_PRESETS


def fit_intrinsics(
    intrinsics: CameraIntrinsics, image_size: tuple[int, int], *, scale: bool, source: str
) -> CameraIntrinsics:
    """``intrinsics`` for images of ``image_size = (width, height)``.

    With ``scale`` (presets) another size is reached by :meth:`CameraIntrinsics.scaled`;
    without, another size is a :class:`LogError` naming ``source`` (a calibration is for the
    image size it was made at).
    """
    width, height = image_size
    if (intrinsics.width, intrinsics.height) == (width, height):
        return intrinsics
    if scale:
        return intrinsics.scaled(width, height)
    msg = (
        f"{source}: intrinsics for {intrinsics.width}x{intrinsics.height} images, "
        f"but the log's images are {width}x{height}"
    )
    raise LogError(msg)


def preset_intrinsics(name: str, image_size: tuple[int, int] | None = None) -> CameraIntrinsics:
    """The preset ``name`` (``freiburg1``, ``freiburg2``, ``freiburg3``), scaled to ``image_size``."""
    key = name.strip().lower()
    if key not in INTRINSICS_PRESETS:
        msg = (
            f"--intrinsics {name}: unknown preset (presets: {', '.join(INTRINSICS_PRESETS)}; "
            "or give a camera_info YAML file)"
        )
        raise LogError(msg)
    preset = INTRINSICS_PRESETS[key]
    if image_size is None:
        return preset
    return fit_intrinsics(preset, image_size, scale=True, source=key)


def _number(data: dict[str, Any], key: str, *, integer: bool = False) -> float:
    if key not in data:
        msg = f"no {key}"
        raise DataError(msg)
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        msg = f"{key} is not a number: {value!r}"
        raise DataError(msg)
    if integer and value != int(value):
        msg = f"{key} is not a whole number of pixels: {value!r}"
        raise DataError(msg)
    return float(value)


def _numbers(value: Any, what: str) -> list[float]:
    if isinstance(value, dict):  # camera_info YAML: {rows, cols, data}
        if "data" not in value:
            msg = f"{what} has no data list"
            raise DataError(msg)
        value = value["data"]
    if value is None:
        return []
    if not isinstance(value, list) or any(
        isinstance(v, bool) or not isinstance(v, int | float) for v in value
    ):
        msg = f"{what} is not a list of numbers: {value!r}"
        raise DataError(msg)
    return [float(v) for v in value]


def _intrinsics_from_mapping(data: Any) -> CameraIntrinsics:
    """Intrinsics of a parsed YAML document in the camera_info or the flat layout (DataError otherwise)."""
    if not isinstance(data, dict):
        msg = "expected a mapping: a camera_info YAML (image_width, image_height, camera_matrix, ...) or width, height, fx, fy, cx, cy"
        raise DataError(msg)
    model = data.get("distortion_model", "plumb_bob")
    if model is None:
        model = "plumb_bob"
    if not isinstance(model, str):
        msg = f"distortion_model is not a name: {model!r}"
        raise DataError(msg)
    if "camera_matrix" in data or "image_width" in data or "image_height" in data:
        width = _number(data, "image_width", integer=True)
        height = _number(data, "image_height", integer=True)
        if "camera_matrix" not in data:
            msg = "no camera_matrix"
            raise DataError(msg)
        K = _numbers(data["camera_matrix"], "camera_matrix")
        if len(K) != 9:
            msg = f"camera_matrix has {len(K)} values, not 9 (3x3, row-major)"
            raise DataError(msg)
        fx, fy, cx, cy = K[0], K[4], K[2], K[5]
        distortion = _numbers(data.get("distortion_coefficients"), "distortion_coefficients")
    else:
        missing = [k for k in ("width", "height", "fx", "fy", "cx", "cy") if k not in data]
        if missing:
            msg = (
                f"no {', '.join(missing)} (expected width, height, fx, fy, cx, cy, or a "
                "camera_info YAML with image_width, image_height, camera_matrix)"
            )
            raise DataError(msg)
        width = _number(data, "width", integer=True)
        height = _number(data, "height", integer=True)
        fx, fy, cx, cy = (_number(data, k) for k in ("fx", "fy", "cx", "cy"))
        distortion = _numbers(data.get("distortion"), "distortion")
    return CameraIntrinsics(
        int(width), int(height), fx, fy, cx, cy, model or "plumb_bob", tuple(distortion)
    )


def load_intrinsics(
    spec: str | Path, image_size: tuple[int, int] | None = None
) -> CameraIntrinsics:
    """The intrinsics ``spec`` names: a preset (``freiburg1``, ``freiburg2``, ``freiburg3``) or a YAML file.

    With ``image_size = (width, height)`` a preset is scaled to it and a file's image size
    must equal it. Any problem (an unknown preset, a missing or corrupt file, a file without
    fx, ...) is a :class:`LogError` naming the option or the file.
    """
    if is_intrinsics_preset(spec):
        return preset_intrinsics(str(spec), image_size)
    path = Path(spec)
    if not path.exists() and path.suffix.lower() not in (".yaml", ".yml"):
        msg = (
            f"--intrinsics {spec}: neither a preset ({', '.join(INTRINSICS_PRESETS)}) "
            "nor an existing YAML file"
        )
        raise LogError(msg)
    if not path.exists():
        msg = f"{path}: no such file (intrinsics YAML)"
        raise LogError(msg)
    data = _read_yaml(path)
    try:
        intrinsics = _intrinsics_from_mapping(data)
    except DataError as exc:
        msg = f"{path}: {exc}"
        raise LogError(msg) from None
    if image_size is None:
        return intrinsics
    return fit_intrinsics(intrinsics, image_size, scale=False, source=str(path))
