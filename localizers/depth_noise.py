"""Axial depth noise of real RGB-D sensors, and registration residuals judged against it.

A depth pixel at range ``z`` [m] is off along its ray by a random error of standard deviation

    sigma(z) = sqrt((a + b z + c (z - z0)^2)^2 + q(z)^2 / 12),   q(z) = q1 z^2 + q0

with ``a + b z + c (z - z0)^2`` the sensor's random error and ``q(z)`` its quantization step
(uniform, variance ``q^2 / 12``). The presets come from the sensors' documentation:

- ``kinect-v1`` (structured light; also Asus Xtion, PrimeSense Carmine): Nguyen, Izadi and
  Lovell (2012), *Modeling Kinect Sensor Noise*, ``sigma = 0.0012 + 0.0019 (z - 0.4)^2`` for
  angles of incidence below 60 deg; the disparity is quantized to 1/8 px with a 7.5 cm baseline
  and a 580 px focal length (Khoshelham and Elberink 2012), so the step is
  ``z^2 / (8 * 580 * 0.075) = 2.87e-3 z^2`` [m] (2.9 mm at 1 m, 2.6 cm at 3 m).
- ``realsense-d400`` (active stereo): Intel's depth RMS error formula
  ``z^2 * subpixel / (f * baseline)`` with subpixel 0.08, f = 385 px (640x480 depth) and a 50 mm
  baseline (D435), i.e. ``4.2e-3 z^2``; depth is stored in 1 mm units.
- ``azure-kinect`` (time of flight, NFOV): Microsoft's hardware specification gives a random
  error of at most 17 mm and a systematic error below 11 mm + 0.1 % of the range; measured
  random errors are a few mm: ``1.5 mm + 0.1 % z`` here, 1 mm units.

A registration's residuals are judged by :func:`noise_ratio`: their robust spread over what
the noise of the two depth measurements of each correspondence explains. 1 means the residuals
are the sensor's noise; a misregistration leaves residuals many times larger.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vico.datasets.errors import LocalizerError

__all__ = ["DEPTH_NOISE", "DepthNoise", "depth_noise", "noise_ratio"]

F64 = NDArray[np.float64]

#: MAD of a standard normal: 1.4826 * MAD estimates the standard deviation.
_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True, slots=True)
class DepthNoise:
    """One sensor's axial depth noise model (see the module docstring for the formula)."""

    name: str
    a: float  # constant term [m]
    b: float  # linear term [m/m]
    c: float  # quadratic term [1/m]
    z0: float  # offset of the quadratic term [m]
    q1: float  # quantization step growing with z^2 [1/m]
    q0: float  # constant quantization step [m]

    def sigma(self, z_m: ArrayLike) -> F64:
        """Standard deviation of the depth error [m] at ranges ``z_m`` [m]."""
        z = np.asarray(z_m, dtype=np.float64)
        random = self.a + self.b * z + self.c * (z - self.z0) ** 2
        step = self.q1 * z * z + self.q0
        return np.sqrt(random * random + step * step / 12.0)


#: The sensors vico knows, by name.
DEPTH_NOISE: dict[str, DepthNoise] = {
    "kinect-v1": DepthNoise("kinect-v1", 0.0012, 0.0, 0.0019, 0.4, 1.0 / (8 * 580 * 0.075), 0.0),
    "realsense-d400": DepthNoise("realsense-d400", 0.0, 0.0, 0.08 / (385 * 0.050), 0.0, 0.0, 0.001),
    "azure-kinect": DepthNoise("azure-kinect", 0.0015, 0.001, 0.0, 0.0, 0.0, 0.001),
}


def depth_noise(name: str) -> DepthNoise:
    """The preset ``name``; an unknown name is a :class:`LocalizerError` listing the known ones."""
    try:
        return DEPTH_NOISE[name]
    except KeyError:
        msg = f"unknown depth sensor {name!r}: known are {', '.join(DEPTH_NOISE)}"
        raise LocalizerError(msg) from None


def noise_ratio(
    residuals_m: ArrayLike, z_a_m: ArrayLike, z_b_m: ArrayLike, noise: DepthNoise
) -> float:
    """Robust spread of registration residuals over the depth noise that explains them.

    ``residuals_m`` are point-to-plane (or axial) residuals of correspondences whose two points
    were measured at ranges ``z_a_m`` and ``z_b_m``; each is divided by the standard deviation
    ``sqrt(sigma(z_a)^2 + sigma(z_b)^2)`` of the difference of two independent measurements,
    and the spread is ``1.4826 * median(|r / sigma|)`` (a standard deviation robust to the
    outliers a truncated correspondence search lets in). NaN without residuals.
    """
    r = np.abs(np.asarray(residuals_m, dtype=np.float64))
    if r.size == 0:
        return math.nan
    s = np.sqrt(noise.sigma(z_a_m) ** 2 + noise.sigma(z_b_m) ** 2)
    return float(_MAD_TO_SIGMA * np.median(r / s))
