"""26-neighbour scale-space extrema (thesis §3.2.1, Fig. 3.2) with a fixed capacity.

A DoG sample is a candidate when |D| > pre-threshold and D is ≥ (maximum) or ≤ (minimum)
all 26 neighbours in the 3×3×3 cube spanning the scales above and below (non-strict, as
OpenCV), in DoG layers 1 … S and at least ``border`` samples from the edges. The cube max/min
are separable (3 passes of a 3-wide max over columns, rows and layers: max-pool style, one
fused XLA loop each).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, Float, Int

from fishtrack.config.sift import SiftConfig

__all__ = ["Candidates", "extrema_capacity", "find_extrema"]


class Candidates(NamedTuple):
    """Fixed-capacity candidate slots of one octave, ordered by (layer, row, col) raster.

    Attributes:
        layer: ``(B, C)`` int32, DoG layer 1 … S.
        row: ``(B, C)`` int32.
        col: ``(B, C)`` int32.
        valid: ``(B, C)`` bool; padding slots are False (and hold layer 1, row/col = border).
        count: ``(B,)`` int32, number of extrema found (may exceed C: overflow).
    """

    layer: Int[Array, "B C"]
    row: Int[Array, "B C"]
    col: Int[Array, "B C"]
    valid: Bool[Array, "B C"]
    count: Int[Array, " B"]


def extrema_capacity(height: int, width: int, config: SiftConfig) -> int:
    """Static candidate capacity of an octave of ``height × width`` samples."""
    if config.extrema_capacity is not None:
        return int(config.extrema_capacity)
    n = config.n_scales_per_octave * height * width
    return int(max(64, min(n, -(-n // 160))))


def _max3(x: Array, axis: int, op) -> Array:
    n = x.shape[axis]
    a = lax.slice_in_dim(x, 0, n - 2, axis=axis)
    b = lax.slice_in_dim(x, 1, n - 1, axis=axis)
    c = lax.slice_in_dim(x, 2, n, axis=axis)
    return op(op(a, b), c)


def extrema_mask(dog: Float[Array, "B L H W"], config: SiftConfig) -> Bool[Array, "B S H W"]:
    """Candidate mask over layers 1 … S of one DoG octave ``(B, S + 2, H, W)``.

    Returns ``(B, S, H, W)`` bool (layer index 0 of the result is DoG layer 1).
    """
    b, l, h, w = dog.shape
    bd = config.border
    cmax = _max3(_max3(_max3(dog, 3, jnp.maximum), 2, jnp.maximum), 1, jnp.maximum)
    cmin = _max3(_max3(_max3(dog, 3, jnp.minimum), 2, jnp.minimum), 1, jnp.minimum)
    centre = dog[:, 1:-1, 1:-1, 1:-1]
    thr = config.effective_pre_threshold
    is_ext = ((centre > thr) & (centre >= cmax)) | ((centre < -thr) & (centre <= cmin))
    rows = jnp.arange(1, h - 1)
    cols = jnp.arange(1, w - 1)
    inside = (((rows >= bd) & (rows < h - bd))[:, None]
              & ((cols >= bd) & (cols < w - bd))[None, :])
    is_ext = is_ext & inside[None, None]
    # Back to full (H, W) with a one-sample frame of False.
    return jnp.pad(is_ext, ((0, 0), (0, 0), (1, 1), (1, 1)))


def find_extrema(dog: Float[Array, "B L H W"], config: SiftConfig,
                 capacity: int | None = None) -> Candidates:
    """Fixed-capacity 26-neighbour extrema of one DoG octave.

    Args:
        dog: ``(B, S + 2, H, W)`` DoG octave (eq. 3.6).
        config: SIFT settings (pre-threshold, border).
        capacity: slots per frame; default :func:`extrema_capacity`.

    Returns:
        :class:`Candidates`; the first ``capacity`` extrema in raster order (layer, row, col).
    """
    b, _, h, w = dog.shape
    cap = capacity if capacity is not None else extrema_capacity(h, w, config)
    mask = extrema_mask(dog, config).reshape(b, -1)
    bd = config.border
    fill = bd * w + bd

    def one(m):
        (idx,) = jnp.nonzero(m, size=cap, fill_value=fill)
        return idx.astype(jnp.int32), jnp.sum(m, dtype=jnp.int32)

    idx, count = jax.vmap(one)(mask)
    valid = jnp.arange(cap)[None, :] < count[:, None]
    hw = h * w
    layer = idx // hw + 1
    rem = idx % hw
    return Candidates(layer=layer.astype(jnp.int32), row=(rem // w).astype(jnp.int32),
                      col=(rem % w).astype(jnp.int32), valid=valid, count=count)
