"""Object location in the image plane (thesis §5.2, eq. 5.1–5.5).

The centroid of a region is the mean pixel position weighted by the characteristic function
I[u, v] (eq. 5.1): ū = Σ u I / Σ I, v̄ = Σ v I / Σ I. The thesis's eq. 5.3–5.4 print u² and v²
in the numerators; that is a typo (it would not be a position), so this module uses u and v.
A soft mask (values in [0, 1]) gives a differentiable, intensity-weighted centroid.

Pixel convention: u = column, v = row, origin top-left, pixel centres at integer coordinates.
Image-frame coordinates (eq. 5.5): origin at the principal point, x to the right, y up:
x_i = u − cx, y_i = −(v − cy). The thesis uses the image centre, cx = (m − 1)/2,
cy = (n − 1)/2 for an m × n (columns × rows) image.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

__all__ = ["Centroid", "region_centroid", "keypoint_centroid", "to_image_frame",
           "from_image_frame", "image_centre"]


class Centroid(NamedTuple):
    """A fish position in pixels.

    Attributes:
        xy: (B, 2) pixel (u = column, v = row); zeros where not valid.
        weight: (B,) the area A = Σ I (eq. 5.2) or the summed keypoint weights.
        valid: (B,) bool, False where the region or the keypoint set is empty.
    """

    xy: Float[Array, "B 2"]
    weight: Float[Array, " B"]
    valid: Bool[Array, " B"]


def region_centroid(mask: Float[Array, "B H W"] | Bool[Array, "B H W"]) -> Centroid:
    """Centroid of a region given by its characteristic function (eq. 5.1–5.4, u not u²).

    Args:
        mask: (B, H, W) characteristic function I[u, v]: bool, or float weights ≥ 0 (a soft
            mask; the centroid is then differentiable with respect to it).

    Returns:
        ``Centroid`` with xy (B, 2) = (ū, v̄) in pixels, weight = A (eq. 5.2), valid = A > 0.

    Raises:
        ValueError: if ``mask`` is not 3-D.
    """
    if mask.ndim != 3:
        raise ValueError(f"region_centroid: mask must be (B, H, W), got shape {mask.shape}")
    dtype = jnp.result_type(mask.dtype, jnp.float32) if mask.dtype == jnp.bool_ else mask.dtype
    w = mask.astype(dtype)
    _, h, wd = w.shape
    rows = jnp.arange(h, dtype=dtype)
    cols = jnp.arange(wd, dtype=dtype)
    area = jnp.sum(w, axis=(1, 2))
    # Row and column sums first: Σ_u Σ_v u I = Σ_u u (Σ_v I), no (H, W) coordinate grids.
    su = jnp.sum(jnp.sum(w, axis=1) * cols[None, :], axis=1)
    sv = jnp.sum(jnp.sum(w, axis=2) * rows[None, :], axis=1)
    valid = area > 0
    safe = jnp.where(valid, area, 1.0)  # double-where: no 0/0 in the value or the gradient
    xy = jnp.stack([jnp.where(valid, su / safe, 0.0), jnp.where(valid, sv / safe, 0.0)], axis=-1)
    return Centroid(xy, area, valid)


def keypoint_centroid(xy: Float[Array, "B K 2"], valid: Bool[Array, "B K"],
                      weights: Float[Array, "B K"] | None = None) -> Centroid:
    """Centre of the matched keypoints (§5.2: SIFT's fish position), optionally weighted.

    Args:
        xy: (B, K) keypoint pixel positions (u, v), padded.
        valid: (B, K) bool, which keypoints count.
        weights: optional (B, K) non-negative weights (e.g. match scores); default 1.

    Returns:
        ``Centroid``: the weighted mean position, the summed weight, valid where it is > 0.
    """
    if xy.ndim != 3 or xy.shape[-1] != 2 or valid.shape != xy.shape[:2]:
        raise ValueError(f"keypoint_centroid: xy must be (B, K, 2) and valid (B, K), got "
                         f"{xy.shape} and {valid.shape}")
    w = jnp.ones(xy.shape[:2], xy.dtype) if weights is None else weights.astype(xy.dtype)
    w = jnp.where(valid, w, 0.0)
    total = jnp.sum(w, axis=1)
    ok = total > 0
    safe = jnp.where(ok, total, 1.0)
    pos = jnp.where(valid[..., None], xy, 0.0)
    mean = jnp.sum(w[..., None] * pos, axis=1) / safe[:, None]
    return Centroid(jnp.where(ok[:, None], mean, 0.0), total, ok)


def image_centre(width: int, height: int) -> tuple[float, float]:
    """The thesis's image-frame origin for an m × n image: ((m − 1)/2, (n − 1)/2) (eq. 5.5)."""
    return (width - 1) / 2.0, (height - 1) / 2.0


def to_image_frame(uv: Float[Array, "... 2"], cx, cy) -> Float[Array, "... 2"]:
    """Pixel (u, v) → image-frame (x_i, y_i) = (u − cx, −(v − cy)), y up (eq. 5.5)."""
    return jnp.stack([uv[..., 0] - cx, -(uv[..., 1] - cy)], axis=-1)


def from_image_frame(xy_i: Float[Array, "... 2"], cx, cy) -> Float[Array, "... 2"]:
    """Image-frame (x_i, y_i) → pixel (u, v) = (x_i + cx, cy − y_i); inverse of eq. 5.5."""
    return jnp.stack([xy_i[..., 0] + cx, cy - xy_i[..., 1]], axis=-1)
