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
import numpy as np
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, Float, Int

from fishtrack.config.sift import SiftConfig

__all__ = ["Candidates", "extrema_capacity", "find_extrema"]


class Candidates(NamedTuple):
    """Fixed-capacity candidate slots, ordered by (octave, layer, row, col) raster.

    Attributes:
        octave: ``(B, C)`` int32 octave index (0 = the base image).
        layer: ``(B, C)`` int32, DoG layer 1 … S.
        row: ``(B, C)`` int32.
        col: ``(B, C)`` int32.
        valid: ``(B, C)`` bool; padding slots are False (and hold layer 1, row/col = border).
        count: ``(B,)`` int32, number of extrema found (may exceed C: overflow).
    """

    octave: Int[Array, "B C"]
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
    return int(max(64, min(n, -(-n // 256))))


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


def find_extrema(dogs: list[Float[Array, "B L Ho Wo"]], config: SiftConfig,
                 capacity: int | None = None) -> Candidates:
    """Fixed-capacity 26-neighbour extrema of all DoG octaves.

    One ``nonzero`` over the concatenated masks of every octave (one op to compile, not
    one per octave).

    Args:
        dogs: O × ``(B, S + 2, H_o, W_o)`` DoG octaves (eq. 3.6).
        config: SIFT settings (pre-threshold, border).
        capacity: slots per frame; default the sum of :func:`extrema_capacity` over octaves.

    Returns:
        :class:`Candidates`; the first ``capacity`` extrema in raster order (octave, layer,
        row, col).
    """
    b = dogs[0].shape[0]
    shapes = [d.shape[2:] for d in dogs]
    cap = capacity if capacity is not None else sum(extrema_capacity(h, w, config)
                                                    for h, w in shapes)
    sizes = np.array([config.n_scales_per_octave * h * w for h, w in shapes], np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    mask = jnp.concatenate([extrema_mask(d, config).reshape(b, -1) for d in dogs], axis=1)

    def one(m):
        (idx,) = jnp.nonzero(m, size=cap, fill_value=0)
        return idx.astype(jnp.int32), jnp.sum(m, dtype=jnp.int32)

    idx, count = jax.vmap(one)(mask)
    valid = jnp.arange(cap)[None, :] < count[:, None]
    octave = (jnp.searchsorted(jnp.asarray(starts[1:], jnp.int32), idx, side="right")
              .astype(jnp.int32))
    start = jnp.asarray(starts, jnp.int32)[octave]
    hs = jnp.asarray([h for h, _ in shapes], jnp.int32)[octave]
    ws = jnp.asarray([w for _, w in shapes], jnp.int32)[octave]
    local = idx - start
    layer = local // (hs * ws) + 1
    rem = local % (hs * ws)
    bd = config.border
    row = jnp.where(valid, rem // ws, bd)
    col = jnp.where(valid, rem % ws, bd)
    return Candidates(octave=octave, layer=jnp.where(valid, layer, 1).astype(jnp.int32),
                      row=row.astype(jnp.int32), col=col.astype(jnp.int32), valid=valid,
                      count=count)
