"""Measurement functions h(x) of the camera and the sonar, via their mountings (eq. 5.5–5.14).

Measurement kinds (``measurements.KIND_*``), each padded to ``M_MAX = 3`` values:

* ``KIND_CAMERA`` (2): the fish's pixel (u, v): P_c = R_cᵀ(p_b − T_c), u = cx + d·Y_c/X_c,
  v = cy + d·Z_c/X_c.
* ``KIND_CAMERA_RANGE`` (3): (u, v, D) with D the monocular (feature-scaling, eq. 5.10–5.12)
  plane distance, which measures X_c.
* ``KIND_SONAR`` (2): (ρ, φ): P_s = R_sᵀ(p_b − T_s), ρ = |P_s| (slant range: the 35° vertical
  beam does not resolve elevation), φ = atan2(Y_s, X_s) (0 ahead, + starboard).
"""

from __future__ import annotations

import jax.numpy as jnp

from .frames import SensorGeometry, body_to_sensor

__all__ = ["KIND_CAMERA", "KIND_CAMERA_RANGE", "KIND_SONAR", "M_MAX", "KIND_DIMS",
           "camera_h", "sonar_h", "measure_body", "dim_mask", "wrap_angle"]

KIND_CAMERA = 0
KIND_CAMERA_RANGE = 1
KIND_SONAR = 2
#: Padded measurement length.
M_MAX = 3
#: Number of used measurement values per kind.
KIND_DIMS = (2, 3, 2)
#: Smallest forward distance (m) used in the projection's division; the camera cannot see a
#: fish behind it, and this keeps h and its Jacobian finite if an estimate wanders there.
_MIN_FORWARD_M = 1e-2


def wrap_angle(a):
    """Wrap an angle to (−π, π]."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def camera_h(p_b, g: SensorGeometry):
    """(u, v, X_c) predicted for a fish at body-frame p_b, (3,)."""
    p = body_to_sensor(p_b, g.camera)
    x = jnp.maximum(p[0], _MIN_FORWARD_M)
    return jnp.stack([g.cx + g.focal_px * p[1] / x, g.cy + g.focal_px * p[2] / x, p[0]])


def sonar_h(p_b, g: SensorGeometry):
    """(ρ, φ, 0) predicted for a fish at body-frame p_b, (3,)."""
    p = body_to_sensor(p_b, g.sonar)
    rho = jnp.sqrt(jnp.sum(p ** 2) + 1e-12)  # eps: finite gradient at the origin
    return jnp.stack([rho, jnp.arctan2(p[1], p[0]), jnp.zeros((), p.dtype)])


def measure_body(p_b, kind, g: SensorGeometry):
    """The padded prediction h for a fish at body-frame p_b and a measurement of ``kind``
    (traced int), (3,)."""
    return jnp.where(kind == KIND_SONAR, sonar_h(p_b, g), camera_h(p_b, g))


def dim_mask(kind):
    """(3,) bool, which of the padded values a measurement of ``kind`` uses."""
    dims = jnp.asarray(KIND_DIMS)[kind]
    return jnp.arange(M_MAX) < dims
