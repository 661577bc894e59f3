"""Sensor frames to the vehicle body frame (thesis §5.3.3, eq. 5.14 generalised).

All frames are X forward, Y starboard, Z down. A sensor i (camera or sonar) is mounted at the
translation T_i (its origin in the body frame) with an optional rotation R_i built from roll,
pitch, yaw (Z-Y-X order: R = R_z(yaw) R_y(pitch) R_x(roll)); a point seen by the sensor at P_i
is in the body frame at P_b = R_i P_i + T_i. The thesis's eq. 5.14 (P_b = T + P_i) is the case
R_i = I, which is the default mounting.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from fishtrack.core.config import SensorMounting

__all__ = ["Mounting", "SensorGeometry", "rotation_from_rpy", "mounting", "sensor_to_body",
           "body_to_sensor", "make_geometry", "DEFAULT_CAMERA_T", "DEFAULT_SONAR_T"]

#: Default mountings (thesis §5.5 layout): camera on the front, sonar on the frontal top.
DEFAULT_CAMERA_T = (0.20, 0.0, 0.05)
DEFAULT_SONAR_T = (0.15, 0.0, -0.10)


class Mounting(NamedTuple):
    """A sensor's pose in the body frame: P_b = R P_i + T (eq. 5.14).

    Attributes:
        R: (3, 3) rotation from the sensor frame to the body frame.
        T: (3,) sensor origin in the body frame, m.
    """

    R: Float[Array, "3 3"]
    T: Float[Array, " 3"]


class SensorGeometry(NamedTuple):
    """Everything the measurement models need about the sensors (a pytree of arrays).

    Attributes:
        focal_px: d = k·f (eq. 5.8), pixels (scalar array).
        cx, cy: principal point, pixels (eq. 5.5's origin).
        camera: camera ``Mounting``.
        sonar: sonar ``Mounting``.
    """

    focal_px: Float[Array, ""]
    cx: Float[Array, ""]
    cy: Float[Array, ""]
    camera: Mounting
    sonar: Mounting


def rotation_from_rpy(roll, pitch, yaw) -> Float[Array, "3 3"]:
    """R = R_z(yaw) R_y(pitch) R_x(roll), sensor → body (aerospace Z-Y-X convention)."""
    roll, pitch, yaw = (jnp.asarray(a) for a in (roll, pitch, yaw))
    cr, sr = jnp.cos(roll), jnp.sin(roll)
    cp, sp = jnp.cos(pitch), jnp.sin(pitch)
    cy, sy = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([
        jnp.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr]),
        jnp.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr]),
        jnp.stack([-sp, cp * sr, cp * cr]),
    ])


def mounting(translation_m=SensorMounting.translation_m, rotation_rpy_rad=SensorMounting.rotation_rpy_rad,
             dtype=jnp.float32) -> Mounting:
    """A ``Mounting`` from a translation and roll/pitch/yaw (or a ``SensorMounting``-like)."""
    if hasattr(translation_m, "translation_m"):
        rotation_rpy_rad = translation_m.rotation_rpy_rad
        translation_m = translation_m.translation_m
    rpy = np.asarray(rotation_rpy_rad, np.float64)
    r = rotation_from_rpy(*[jnp.asarray(a, dtype) for a in rpy])
    return Mounting(r.astype(dtype), jnp.asarray(translation_m, dtype))


def _lift(t, p):
    # Explicit broadcast of a (3,) translation over p's leading axes (rank promotion is off).
    return jnp.reshape(t, (1,) * (jnp.ndim(p) - 1) + (3,))


def sensor_to_body(p_sensor: Float[Array, "... 3"], m: Mounting) -> Float[Array, "... 3"]:
    """P_b = R P_i + T (eq. 5.14 with rotation)."""
    return jnp.einsum("ij,...j->...i", m.R, p_sensor) + _lift(m.T, p_sensor)


def body_to_sensor(p_body: Float[Array, "... 3"], m: Mounting) -> Float[Array, "... 3"]:
    """P_i = Rᵀ (P_b − T), the inverse of eq. 5.14."""
    return jnp.einsum("ji,...j->...i", m.R, p_body - _lift(m.T, p_body))


def make_geometry(focal_px: float, cx: float, cy: float, camera_mounting=None,
                  sonar_mounting=None, dtype=jnp.float32) -> SensorGeometry:
    """Build a ``SensorGeometry``.

    Args:
        focal_px, cx, cy: camera intrinsics in pixels (or pass ``CameraIntrinsics``-like as
            ``focal_px`` and None for cx, cy).
        camera_mounting, sonar_mounting: ``Mounting``, ``SensorMounting``-like objects, or
            None for the defaults (camera T = (0.20, 0, 0.05) m, sonar (0.15, 0, −0.10) m,
            unrotated).
        dtype: float dtype of the arrays.
    """
    if hasattr(focal_px, "focal_px"):
        intr = focal_px
        focal_px, cx, cy = intr.focal_px, intr.cx, intr.cy
    def _m(m, default):
        if m is None:
            return mounting(default, dtype=dtype)
        if isinstance(m, Mounting):
            return Mounting(jnp.asarray(m.R, dtype), jnp.asarray(m.T, dtype))
        return mounting(m, dtype=dtype)
    return SensorGeometry(jnp.asarray(focal_px, dtype), jnp.asarray(cx, dtype),
                          jnp.asarray(cy, dtype), _m(camera_mounting, DEFAULT_CAMERA_T),
                          _m(sonar_mounting, DEFAULT_SONAR_T))
