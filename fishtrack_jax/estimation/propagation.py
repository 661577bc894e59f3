"""First-order error propagation Σ = J C Jᵀ with J from autodiff (thesis eq. 5.13).

``propagate(fn, x, C)`` takes any differentiable measurement function; ``camera_state`` is the
thesis's case: from the image position (u, v) and a range (sonar or feature scaling) to the
fish's distance X, yaw (lateral) Y, depth Z and bearing ψ, with their covariance.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .camera import bearing_from_optical_axis, point_from_plane_distance, point_from_slant_range
from .image_plane import to_image_frame

__all__ = ["propagate", "camera_state", "camera_state_function"]


def propagate(fn: Callable, x: Float[Array, " n"], cov: Float[Array, "n n"]):
    """Σ = J C Jᵀ, J = ∂fn/∂x at x (eq. 5.13), J by ``jax.jacfwd``.

    Args:
        fn: differentiable map (n,) → (m,).
        x: (n,) the point of linearisation (the measurement).
        cov: (n, n) C, the covariance of x.

    Returns:
        (y, Σ): fn(x) (m,) and its covariance (m, m).
    """
    y = fn(x)
    j = jax.jacfwd(fn)(x)
    return y, j @ cov @ j.T


def camera_state_function(focal_px, cx, cy, slant: bool = False):
    """The map (u, v, D) → (X, Y, Z, ψ) of eq. 5.9 (axes corrected) plus the bearing.

    ``slant=False``: D is the plane distance (the thesis). ``slant=True``: D is the Euclidean
    range along the ray (exact pinhole).
    """
    def fn(m):
        xy_i = to_image_frame(m[:2], cx, cy)
        p = (point_from_slant_range(xy_i, m[2], focal_px) if slant
             else point_from_plane_distance(xy_i, m[2], focal_px))
        return jnp.concatenate([p, bearing_from_optical_axis(xy_i, focal_px)[None]])
    return fn


def camera_state(uv: Float[Array, "B 2"], distance: Float[Array, " B"],
                 cov: Float[Array, "B 3 3"], focal_px, cx, cy, slant: bool = False):
    """Camera-frame position and bearing with covariance, batched (eq. 5.9, 5.13).

    Args:
        uv: (B, 2) fish pixel position (u, v).
        distance: (B,) range D, m (plane distance, or slant range with ``slant=True``).
        cov: (B, 3, 3) covariance C of (u, v, D): diag(σu², σv², σD²) for independent errors.
        focal_px, cx, cy: intrinsics in pixels.
        slant: how D is read (see ``camera_state_function``).

    Returns:
        (state, Σ): state (B, 4) = (X, Y, Z, ψ) — distance, yaw offset, depth offset (m) and
        bearing (rad) — and Σ (B, 4, 4).
    """
    fn = camera_state_function(focal_px, cx, cy, slant)
    m = jnp.concatenate([uv, distance[:, None]], axis=-1)
    return jax.vmap(lambda mi, ci: propagate(fn, mi, ci))(m, cov)
