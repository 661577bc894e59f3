"""Canny edge detector, batched and jit-compatible (thesis §2.5.1, eq. 2.15–2.19).

Steps: Gaussian smoothing (eq. 2.15), 3×3 Sobel derivatives (eq. 2.16–2.17, the derivative of
the smoothed image), L2 gradient magnitude (eq. 2.18), direction quantised to four sectors
(eq. 2.19), non-maximum suppression, double threshold T_low < T_high, and 8-connected
hysteresis as a bounded ``lax.while_loop`` of 3×3 dilations that stops once nothing changes
(no host sync; at most ``max_hysteresis_iters`` steps). Derivatives are rounded to multiples of
``GRADIENT_QUANTUM`` first, so that ties in the suppression are exact (as with OpenCV's integer
derivatives) and the torch twin agrees pixel for pixel.

Conventions follow ``cv2.Canny(img8, 255·T_low, 255·T_high, apertureSize=3,
L2gradient=True)`` applied to the smoothed image: Sobel with a replicated border, OpenCV's
sector tests (tan 22.5°) and its tie-breaking (strictly greater than the previous neighbour,
greater-or-equal to the next; both strict on diagonals). Differences from OpenCV: OpenCV
computes on 8-bit data (16-bit integer derivatives) and links weak pixels without a bound;
here the input is float and the linking is bounded (an edge chain longer than the bound is cut).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from fishtrack.core.config.features import CannyConfig
from fishtrack.core.types import CannyResult  # one definition for both backends

__all__ = [
    "CannyResult",
    "gaussian_kernel1d",
    "gaussian_blur",
    "sobel",
    "non_max_suppression",
    "hysteresis",
    "canny",
]

#: tan(22.5°): the sector boundary of OpenCV's non-maximum suppression.
TAN_22_5 = math.tan(math.radians(22.5))
#: tan(67.5°).
TAN_67_5 = math.tan(math.radians(67.5))
#: Derivatives are rounded to multiples of this (in [0, 1]-image units) before the magnitude and
#: the non-maximum suppression. OpenCV's derivatives are integers, so symmetric structures give
#: exactly equal magnitudes and its tie-breaking is well defined; in float, summation order
#: (XLA vs torch) would break such ties at random. 2^-12 is far below any edge threshold.
GRADIENT_QUANTUM = 2.0**-12


def gaussian_kernel1d(sigma: float | jax.Array, ksize: int) -> Float[Array, "k"]:
    """Normalised 1-D Gaussian taps exp(−u²/2σ²) / Σ, u = −k//2..k//2 (``cv2.getGaussianKernel``)."""
    r = int(ksize) // 2
    u = jnp.arange(-r, r + 1, dtype=jnp.float32)
    g = jnp.exp(-0.5 * u**2 / jnp.square(sigma))
    return g / jnp.sum(g)


def _shift_sum(x: jax.Array, taps: jax.Array, axis: int, mode: str) -> jax.Array:
    # Small separable correlation as a sum of shifted slices: cheap and fusable for ≤ 7 taps.
    k = taps.shape[0]
    r = k // 2
    pad = [(0, 0)] * x.ndim
    pad[axis] = (r, r)
    xp = jnp.pad(x, pad, mode=mode)
    n = x.shape[axis]
    out = jnp.zeros_like(x)
    for i in range(k):
        out = out + taps[i] * jax.lax.slice_in_dim(xp, i, i + n, axis=axis)
    return out


def gaussian_blur(
    images: Float[Array, "B H W"], sigma: float | jax.Array, ksize: int
) -> Float[Array, "B H W"]:
    """Separable Gaussian smoothing (eq. 2.15), reflect-101 border (``cv2.GaussianBlur``)."""
    if int(ksize) <= 1:
        return images
    g = gaussian_kernel1d(sigma, ksize)
    return _shift_sum(_shift_sum(images, g, 2, "reflect"), g, 1, "reflect")


def sobel(images: Float[Array, "B H W"]) -> tuple[Float[Array, "B H W"], Float[Array, "B H W"]]:
    """3×3 Sobel derivatives (gx along columns, gy along rows), replicated border.

    gx = [1 2 1]ᵀ ⊗ [−1 0 1] (correlation), as ``cv2.Sobel(…, 1, 0, ksize=3)``; unnormalised,
    so a unit step gives |g| = 4.
    """
    d = jnp.asarray([-1.0, 0.0, 1.0], jnp.float32)
    s = jnp.asarray([1.0, 2.0, 1.0], jnp.float32)
    gx = _shift_sum(_shift_sum(images, d, 2, "edge"), s, 1, "edge")
    gy = _shift_sum(_shift_sum(images, s, 2, "edge"), d, 1, "edge")
    return gx, gy


def _neighbour(x: jax.Array, dy: int, dx: int) -> jax.Array:
    """x[b, i + dy, j + dx] with zeros outside (a zero neighbour never suppresses)."""
    h, w = x.shape[1], x.shape[2]
    xp = jnp.pad(x, ((0, 0), (1, 1), (1, 1)))
    return xp[:, 1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]


def non_max_suppression(
    magnitude: Float[Array, "B H W"], gx: Float[Array, "B H W"], gy: Float[Array, "B H W"]
) -> Bool[Array, "B H W"]:
    """Keep pixels whose magnitude is a local maximum across the edge (four sectors, eq. 2.19).

    Sectors as OpenCV: |gy| < tan22.5·|gx| compares left/right; |gy| > tan67.5·|gx| compares
    up/down; else the diagonal given by the sign of gx·gy. Ties: > the previous neighbour and
    ≥ the next (OpenCV), both strict on diagonals.
    """
    m = magnitude
    ax, ay = jnp.abs(gx), jnp.abs(gy)
    horiz = ay < TAN_22_5 * ax
    vert = ay > TAN_67_5 * ax
    same_sign = (gx * gy) >= 0.0  # OpenCV: s = +1 unless the signs differ
    keep_h = (m > _neighbour(m, 0, -1)) & (m >= _neighbour(m, 0, 1))
    keep_v = (m > _neighbour(m, -1, 0)) & (m >= _neighbour(m, 1, 0))
    keep_d_same = (m > _neighbour(m, -1, -1)) & (m > _neighbour(m, 1, 1))
    keep_d_diff = (m > _neighbour(m, -1, 1)) & (m > _neighbour(m, 1, -1))
    keep_d = jnp.where(same_sign, keep_d_same, keep_d_diff)
    return jnp.where(horiz, keep_h, jnp.where(vert, keep_v, keep_d))


def _dilate8(x: jax.Array) -> jax.Array:
    """3×3 binary dilation (8-connectivity), zeros outside."""
    xp = jnp.pad(x, ((0, 0), (1, 1), (1, 1)))
    h, w = x.shape[1], x.shape[2]
    out = x
    for dy in range(3):
        for dx in range(3):
            out = out | xp[:, dy : dy + h, dx : dx + w]
    return out


def hysteresis(
    strong: Bool[Array, "B H W"], weak: Bool[Array, "B H W"], max_iters: int = 64
) -> tuple[Bool[Array, "B H W"], jax.Array]:
    """Edge linking (§2.5.1 step 6): weak pixels 8-connected to strong ones join the edges.

    A bounded ``lax.while_loop``: each step dilates the edge set by one pixel inside the weak
    set; it stops when a step changes nothing or after ``max_iters`` steps.

    Args:
        strong: (B, H, W) bool, pixels above T_high. weak: (B, H, W) bool, pixels above T_low
            (a superset of strong).
        max_iters: bound on the steps (static).

    Returns:
        (edges (B, H, W) bool, iterations () int32).
    """
    cand = weak | strong

    def cond(state):
        _, changed, it = state
        return changed & (it < max_iters)

    def body(state):
        e, _, it = state
        grown = _dilate8(e) & cand
        return grown, jnp.any(grown != e), it + 1

    edges, _, iters = jax.lax.while_loop(
        cond, body, (strong, jnp.asarray(True), jnp.asarray(0, jnp.int32))
    )
    return edges, iters


def canny(
    images: Float[Array, "B H W"],
    config: CannyConfig | None = None,
    *,
    low_threshold: float | jax.Array | None = None,
    high_threshold: float | jax.Array | None = None,
    sigma: float | jax.Array | None = None,
) -> CannyResult:
    """Canny edges of each frame (§2.5.1).

    Args:
        images: (B, H, W) float in [0, 1].
        config: ``CannyConfig``; the keyword floats override its values (may be traced).

    Returns:
        ``CannyResult`` with the (B, H, W) bool edge map.

    Raises:
        ValueError: images not (B, H, W).
    """
    if images.ndim != 3:
        raise ValueError(f"canny: expected (B, H, W), got shape {images.shape}")
    cfg = config or CannyConfig()
    lo = cfg.low_threshold if low_threshold is None else low_threshold
    hi = cfg.high_threshold if high_threshold is None else high_threshold
    sg = cfg.sigma if sigma is None else sigma
    x = images.astype(jnp.float32)
    if cfg.ksize > 1 and (sigma is not None or cfg.sigma > 0):
        x = gaussian_blur(x, sg, cfg.ksize)
    gx, gy = sobel(x)
    gx = jnp.round(gx / GRADIENT_QUANTUM) * GRADIENT_QUANTUM
    gy = jnp.round(gy / GRADIENT_QUANTUM) * GRADIENT_QUANTUM
    mag = jnp.sqrt(gx * gx + gy * gy)
    nms = non_max_suppression(mag, gx, gy)
    weak = nms & (mag > lo)
    strong = nms & (mag > hi)
    edges, iters = hysteresis(strong, weak, cfg.max_hysteresis_iters)
    return CannyResult(edges=edges, magnitude=mag, gx=gx, gy=gy, iterations=iters)
