"""Elementwise helpers shared by the SIFT stages."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

# atan on [0, 1] by a 7th-order odd polynomial (max error 0.012° over the circle).
_A1, _A3, _A5, _A7 = 1.0, -0.327622764, 0.15931422, -0.0464964749
_HALF_PI = 1.5707963267948966
_PI = 3.141592653589793


def fast_atan2(y: Float[Array, "..."], x: Float[Array, "..."]) -> Float[Array, "..."]:
    """atan2(y, x) in (−π, π] by octant reduction and a polynomial (error < 0.012°).

    XLA's CPU ``atan2`` is not vectorised (about 16× slower than this on the 2-core CPU);
    OpenCV's SIFT uses a polynomial ``fastAtan2`` too. Returns 0 at (0, 0). Differentiable
    away from the octant boundaries' measure-zero kinks.

    The octant swap is one predicate and ``where`` rather than ``jnp.minimum``/``maximum``:
    their JVP routes the tangent by the exact test ``x == min(x, y)``, and under ``jit``
    XLA CPU recomputes x in several fused kernels whose FMA contraction differs in the last
    bit, so the test fails for ~25 % of samples and reverse mode drops ∂/∂(min |x|, |y|)
    (the JAX issue jax-ml/jax#40564, seen there on GPU). A ``where``'s JVP only selects.
    """
    ax = jnp.abs(x)
    ay = jnp.abs(y)
    swap = ay > ax  # |y| is the larger: a = |x| / |y|, angle π/2 − atan(a)
    mn = jnp.where(swap, ax, ay)
    mx = jnp.where(swap, ay, ax)
    ok = mx > 0
    a = jnp.where(ok, mn / jnp.where(ok, mx, 1.0), 0.0)
    s = a * a
    r = (((_A7 * s + _A5) * s + _A3) * s + _A1) * a
    r = jnp.where(swap, _HALF_PI - r, r)
    r = jnp.where(x < 0, _PI - r, r)
    return jnp.where(y < 0, -r, r)
