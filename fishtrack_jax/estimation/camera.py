"""Camera geometry (thesis §5.3.2, eq. 5.8–5.9): from an image position and a range to the
fish's position in the camera frame.

Camera frame: X along the optical axis (forward), Y starboard, Z down. With d = k·f the focal
length in pixels (eq. 5.8) a point P = (X, Y, Z) projects to u = cx + d·Y/X, v = cy + d·Z/X,
so in image-frame coordinates (eq. 5.5, y up) x_i = d·Y/X and y_i = −d·Z/X.

Two ways to place the fish from a range:

* **Plane distance** (what the thesis does, eq. 5.9): D is "the distance between the target
  plane and the camera", i.e. X. Then Y = x_i/d · D and Z = −y_i/d · D. The thesis prints
  Y_v = y_i/(kf)·D and Z_v = x_i/(kf)·D, pairing image x with depth; that is a slip (image x is
  lateral, image y vertical; README, Conventions) and it also loses the sign of y (y up, Z down). The
  thesis feeds the sonar's slant range in as D, which over-states X by a factor
  √(1 + (x_i² + y_i²)/d²) (3 % at 14° off axis).
* **Slant range along the ray** (exact pinhole): ρ = |P|; P = ρ · (d, x_i, −y_i)/√(d² + x_i² +
  y_i²). Use this with a Euclidean range (the sonar's, after moving it to the camera origin).

Bearing ψ from the optical axis: ψ = atan2(x_i, d) = atan2(Y, X), the horizontal angle
(positive to starboard). Elevation: atan2(−y_i, √(d² + x_i²)), positive downwards.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["offsets_from_plane_distance", "point_from_plane_distance", "point_from_slant_range",
           "bearing_from_optical_axis", "elevation_from_optical_axis", "project", "ray_direction"]


def offsets_from_plane_distance(xy_i: Float[Array, "... 2"], distance: Float[Array, "..."],
                                focal_px) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
    """Lateral Y and vertical Z offsets (eq. 5.9, axes corrected) from a plane distance.

    Args:
        xy_i: (..., 2) image-frame coordinates (x_i right, y_i up), pixels (eq. 5.5).
        distance: (...) D, the distance X of the fish's plane along the optical axis, m.
        focal_px: d = k·f, pixels (eq. 5.8).

    Returns:
        (Y, Z) in metres: Y = x_i/d·D (starboard positive), Z = −y_i/d·D (down positive).
    """
    return xy_i[..., 0] / focal_px * distance, -xy_i[..., 1] / focal_px * distance


def point_from_plane_distance(xy_i: Float[Array, "... 2"], distance: Float[Array, "..."],
                              focal_px) -> Float[Array, "... 3"]:
    """Camera-frame point (D, Y, Z) of eq. 5.9 (axes corrected) from a plane distance D."""
    y, z = offsets_from_plane_distance(xy_i, distance, focal_px)
    return jnp.stack([jnp.broadcast_to(distance, y.shape), y, z], axis=-1)


def ray_direction(xy_i: Float[Array, "... 2"], focal_px) -> Float[Array, "... 3"]:
    """Unit vector of the viewing ray through an image-frame point, camera frame."""
    d = jnp.broadcast_to(jnp.asarray(focal_px, xy_i.dtype), xy_i.shape[:-1])
    ray = jnp.stack([d, xy_i[..., 0], -xy_i[..., 1]], axis=-1)
    return ray / jnp.linalg.norm(ray, axis=-1, keepdims=True)


def point_from_slant_range(xy_i: Float[Array, "... 2"], slant_range: Float[Array, "..."],
                           focal_px) -> Float[Array, "... 3"]:
    """Exact pinhole placement: the point at Euclidean distance ρ along the viewing ray.

    Args:
        xy_i: (..., 2) image-frame coordinates, pixels.
        slant_range: (...) ρ = |P| from the camera's optical centre, m.
        focal_px: d, pixels.

    Returns:
        (..., 3) camera-frame point P = ρ · (d, x_i, −y_i)/√(d² + x_i² + y_i²).
    """
    return slant_range[..., None] * ray_direction(xy_i, focal_px)


def bearing_from_optical_axis(xy_i: Float[Array, "... 2"], focal_px) -> Float[Array, "..."]:
    """Horizontal bearing ψ = atan2(x_i, d) = atan2(Y, X), radians, + to starboard."""
    return jnp.arctan2(xy_i[..., 0], focal_px)


def elevation_from_optical_axis(xy_i: Float[Array, "... 2"], focal_px) -> Float[Array, "..."]:
    """Elevation atan2(Z, √(X² + Y²)) = atan2(−y_i, √(d² + x_i²)), radians, + downwards."""
    return jnp.arctan2(-xy_i[..., 1], jnp.sqrt(focal_px ** 2 + xy_i[..., 0] ** 2))


def project(p_cam: Float[Array, "... 3"], focal_px, cx, cy) -> Float[Array, "... 2"]:
    """Pinhole projection (eq. 5.8) of camera-frame points to pixels (u, v)."""
    x = p_cam[..., 0]
    return jnp.stack([cx + focal_px * p_cam[..., 1] / x, cy + focal_px * p_cam[..., 2] / x], axis=-1)
