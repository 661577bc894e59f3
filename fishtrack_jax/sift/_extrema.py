"""26-neighbour scale-space extrema (thesis §3.2.1, Fig. 3.2) with a fixed capacity.

A DoG sample is a candidate when |D| > pre-threshold and D is ≥ (maximum) or ≤ (minimum)
all 26 neighbours in the 3×3×3 cube spanning the scales above and below (non-strict, as
OpenCV), in DoG layers 1 … S and at least ``border`` samples from the edges. The detector
compares each sample with its 26 neighbours on the flat DoG buffer (shifts of ±1, ±W and
±H·W samples, see ``_flat_mask``); :func:`extrema_mask` is the separable cube max/min form
(3 passes of a 3-wide max over layers, rows and columns) on a 4-D octave.
"""

from __future__ import annotations

import jax
import numpy as np
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, Float

from fishtrack.core.config.sift import SiftConfig
from fishtrack.core.types import Candidates  # one definition for both backends

__all__ = ["Candidates", "extrema_capacity", "extrema_mask", "find_extrema"]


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


# Candidates are compacted in chunks of this many columns: one cumsum over the chunk counts
# and a search per slot, then the slot's bit inside its chunk (a tiny triangular matmul).
_CHUNK = 32
_INCLUSIVE = np.triu(np.ones((_CHUNK, _CHUNK), np.float32))  # x @ T = inclusive prefix count


def extrema_mask(dog: Float[Array, "B L H W"], config: SiftConfig) -> Bool[Array, "B S H W"]:
    """Candidate mask over layers 1 … S of one DoG octave ``(B, S + 2, H, W)``.

    Returns ``(B, S, H, W)`` bool (layer index 0 of the result is DoG layer 1). The DoG is
    edge-padded so that the cube max/min exist at every sample; samples within ``border``
    of the edges are False. (The detector uses the flat-buffer form, :func:`find_extrema`.)
    """
    b, l, h, w = dog.shape
    bd = config.border
    dp = jnp.pad(dog, ((0, 0), (0, 0), (1, 1), (1, 1)), mode="edge")
    cmax = _max3(_max3(_max3(dp, 3, jnp.maximum), 2, jnp.maximum), 1, jnp.maximum)
    cmin = _max3(_max3(_max3(dp, 3, jnp.minimum), 2, jnp.minimum), 1, jnp.minimum)
    centre = dp[:, 1:-1, 1:-1, 1:-1]
    thr = config.effective_pre_threshold
    is_ext = ((centre > thr) & (centre >= cmax)) | ((centre < -thr) & (centre <= cmin))
    rows = np.arange(h)
    cols = np.arange(w)
    inside = (((rows >= bd) & (rows < h - bd))[:, None]
              & ((cols >= bd) & (cols < w - bd))[None, :])
    return is_ext & jnp.asarray(inside)[None, None]


def _flat_mask(dog_flat: Float[Array, "B T"], start: int, levels: int, h: int, w: int,
               config: SiftConfig) -> Bool[Array, "B N"]:
    """Candidate mask of one octave's layers 1 … S, read straight from the flat DoG buffer.

    In the flat (layer, row, col) order the 26 neighbours sit at offsets ±1, ±W and ±H·W, so
    the comparisons read 1-D shifted slices of the buffer: no padding copy of the octave,
    and the mask comes out in raster order. Samples whose neighbourhood would wrap
    across a row or layer are within ``border`` ≥ 1 of an edge and are excluded.
    """
    hw = h * w
    s = levels - 2
    bd = config.border
    # Centres from the second row of layer 1 to the second-last row of layer S (everything
    # else is within the border): all their neighbours lie inside this octave's buffer.
    a, e = start + hw + w + 1, start + (s + 1) * hw - w - 1
    nc = e - a
    x = lax.slice_in_dim(dog_flat, start, start + levels * hw, axis=1)
    centre = lax.slice_in_dim(x, a - start, e - start, axis=1)
    # Minima are maxima of −D: with σ = sign(D), a sample is kept when σ·D > threshold and
    # σ·D ≥ σ·D(n) for all 26 neighbours n. One chain of 26 comparisons against shifted
    # slices of the buffer, instead of a separable cube max and min, which XLA recomputed
    # at 9 offsets inside one fusion after copying 3 shifted slabs of the octave: the
    # octave-0 mask 24 → 11 ms, the 640×480 detector ~8 % faster (identical keypoints).
    sign = jnp.where(centre >= 0, 1.0, -1.0)
    folded = centre * sign
    is_ext = folded > config.effective_pre_threshold
    for dl in (-hw, 0, hw):
        for dr in (-w, 0, w):
            for dc in (-1, 0, 1):
                o = dl + dr + dc
                if o:
                    nb = lax.slice_in_dim(x, a - start + o, e - start + o, axis=1)
                    is_ext = is_ext & (folded >= sign * nb)
    i = lax.broadcasted_iota(jnp.int32, (1, nc), 1) + (w + 1)  # raster index in layers 1 … S
    r = (i % hw) // w
    c = i % w
    inside = (r >= bd) & (r < h - bd) & (c >= bd) & (c < w - bd)
    return is_ext & inside  # raster positions w + 1 … s·h·w − w − 2


def find_extrema(dogs: list[Float[Array, "B L Ho Wo"]], config: SiftConfig,
                 capacity: int | None = None) -> Candidates:
    """Fixed-capacity 26-neighbour extrema of all DoG octaves.

    Args:
        dogs: O × ``(B, S + 2, H_o, W_o)`` DoG octaves (eq. 3.6).
        config: SIFT settings (pre-threshold, border).
        capacity: slots per frame; default the sum of :func:`extrema_capacity` over octaves.

    Returns:
        :class:`Candidates`; the first ``capacity`` extrema in raster order (octave, layer,
        row, col).
    """
    b = dogs[0].shape[0]
    flat = jnp.concatenate([d.reshape(b, -1) for d in dogs], axis=1)
    sizes = [int(np.prod(d.shape[1:])) for d in dogs]
    base = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    return find_extrema_flat(flat, [(int(o0),) + tuple(d.shape[1:]) for o0, d in zip(base, dogs)],
                             config, capacity)


def find_extrema_flat(dog_flat: Float[Array, "B T"], octaves: list[tuple[int, int, int, int]],
                      config: SiftConfig, capacity: int | None = None) -> Candidates:
    """:func:`find_extrema` on the flat DoG buffer (``_flat``) the detector builds.

    Each octave's mask (flat raster order) is cut into chunks of ``_CHUNK`` samples. Slot k
    (the k-th extremum in raster order) finds its chunk by a binary search in the
    cumulative chunk counts and its position by the inclusive count inside the chunk —
    O(samples / chunk + C·log) work instead of ``nonzero``'s scatter over every sample.

    Args:
        dog_flat: ``(B, T)`` DoG of all octaves.
        octaves: per octave, static (offset in the buffer, levels S + 2, H_o, W_o).
        config: SIFT settings.
        capacity: slots per frame; default the sum of :func:`extrema_capacity`.
    """
    if config.border < 1:
        raise ValueError(f"SiftConfig.border must be >= 1 for the 3×3×3 test, got {config.border}")
    b = dog_flat.shape[0]
    s = config.n_scales_per_octave
    shapes = [(h, w) for _, _, h, w in octaves]
    cap = capacity if capacity is not None else sum(extrema_capacity(h, w, config)
                                                    for h, w in shapes)
    sizes = [s * h * w for h, w in shapes]
    nchunks = np.array([-(-n // _CHUNK) for n in sizes], np.int64)
    starts = np.concatenate([[0], np.cumsum(nchunks)[:-1]])
    bits, counts = [], []
    for (o0, levels, h, w), n, nc in zip(octaves, sizes, nchunks):
        m = _flat_mask(dog_flat, o0, levels, h, w, config)
        m = jnp.pad(m, ((0, 0), (w + 1, int(nc) * _CHUNK - n + w + 1))).reshape(b, -1, _CHUNK)
        bits.append(m)
        counts.append(jnp.sum(m, axis=-1, dtype=jnp.int32))
    bits = jnp.concatenate(bits, axis=1)  # (B, NC, CHUNK)
    counts = jnp.concatenate(counts, axis=1)  # (B, NC)
    n_total = bits.shape[1]
    slots = jnp.arange(cap, dtype=jnp.int32)
    tri = jnp.asarray(_INCLUSIVE)

    def one(bits_f, counts_f):
        csum = jnp.cumsum(counts_f)
        chunk = jnp.searchsorted(csum, slots, side="right", method="scan").astype(jnp.int32)
        chunk = jnp.minimum(chunk, n_total - 1)
        rank = slots - (csum[chunk] - counts_f[chunk])  # rank of the slot inside its chunk
        inclusive = bits_f[chunk].astype(jnp.float32) @ tri  # (cap, CHUNK), exact small ints
        pos = jnp.argmax(inclusive > rank[:, None].astype(jnp.float32), axis=1)
        return chunk, pos.astype(jnp.int32), csum[-1]

    chunk, pos, count = jax.vmap(one)(bits, counts)
    valid = slots[None, :] < count[:, None]
    octave = (jnp.searchsorted(jnp.asarray(starts[1:], jnp.int32), chunk, side="right")
              .astype(jnp.int32))
    local = (chunk - jnp.asarray(starts, jnp.int32)[octave]) * _CHUNK + pos  # raster index
    hs = jnp.asarray([h for h, _ in shapes], jnp.int32)[octave]
    ws = jnp.asarray([w for _, w in shapes], jnp.int32)[octave]
    layer = local // (hs * ws) + 1
    rem = local % (hs * ws)
    bd = config.border
    row = jnp.where(valid, rem // ws, bd)
    col = jnp.where(valid, rem % ws, bd)
    return Candidates(octave=octave, layer=jnp.where(valid, layer, 1).astype(jnp.int32),
                      row=row.astype(jnp.int32), col=col.astype(jnp.int32), valid=valid,
                      count=count.astype(jnp.int32))
