"""128-d SIFT descriptors (thesis §3.2.4; Lowe 2004 §6.1) on a rotated sample grid.

The descriptor of a keypoint at octave position p, σ_oct and orientation θ covers
(d + 1) × (d + 1) cells of width w = 3 σ_oct in the keypoint frame (x-axis along θ, y-axis
θ + 90° in the y-down pixel frame, as OpenCV's rotated grid). It is integrated on a fixed
grid of ``m = desc_samples_per_cell`` samples per cell side: n = (d + 1)·m samples per axis at
cell coordinates u = −(d + 1)/2 + (i + ½)/m. At each sample the gradient (gx, gy) is
interpolated bilinearly from the Gaussian level of the keypoint's layer, its orientation is
taken relative to θ, and its magnitude votes trilinearly: tent weights into the 2 nearest
cells along each spatial axis and the 2 nearest of the 8 orientation bins, times a Gaussian
window of σ = d/2 cells (Lowe's "half the descriptor window width").

Because the sample grid is fixed in keypoint-frame units, the spatial tent × Gaussian weights
are one constant (n, d) matrix per axis, and the trilinear vote is two small contractions
(no scatter): hist[r, c, o] = Σ_i Σ_j Wr[i, r] Wc[j, c] mag[i, j] tent_o(i, j)[o].

Layout (OpenCV's): index (r·d + c)·bins + o, r the cell row (along the keypoint y-axis), c the
cell column, o the orientation bin of (θ − θ_gradient) mod 2π — OpenCV bins its y-up angle
difference, which is this. Then L2-normalise, clamp at ``desc_clamp``, renormalise
(optionally RootSIFT). Differentiable in the image.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from fishtrack.core.config.sift import SiftConfig
from fishtrack.core.plans import spatial_weights  # shared static plan

from ._flat import FlatLayout, gather, gather_windows, octave_table
from ._math import fast_atan2

__all__ = ["spatial_weights", "descriptor_histograms", "descriptor_histograms_from_levels",
           "normalize_descriptors"]

_EPS = 1e-12
_TINY = np.float32(1e-30)  # below any squared gradient of a level, above f32's min normal
_SQRT_TINY = np.sqrt(_TINY)  # float32, so that the magnitude of a zero gradient is exactly 0


def descriptor_histograms(grad_flat: Float[Array, "B T 2"], layout: FlatLayout,
                          octave: Int[Array, "B K"], layer: Int[Array, "B K"],
                          pos: Float[Array, "B K 2"], sigma_oct: Float[Array, "B K"],
                          angle: Float[Array, "B K"], valid: Bool[Array, "B K"],
                          config: SiftConfig) -> Float[Array, "B K D"]:
    """Raw (unnormalised) descriptor histograms ``(B, K, d·d·bins)``.

    Args:
        grad_flat: ``(B, T, 2)`` flat gradients of Gaussian levels 1 … S.
        layout: its layout.
        octave, layer: ``(B, K)`` int, layer 1 … S.
        pos: ``(B, K, 2)`` float (x, y) in octave samples.
        sigma_oct: ``(B, K)`` σ in octave samples.
        angle: ``(B, K)`` orientation θ, radians, y-down frame.
        valid: ``(B, K)``; invalid slots give zeros.
    """
    x0, y0, fx, fy, inside, i00, wq, _ = _grid(layout, octave, layer, pos, sigma_oct, angle,
                                                valid, config)
    g00 = gather(grad_flat, i00)
    g01 = gather(grad_flat, i00 + 1)
    g10 = gather(grad_flat, i00 + wq)
    g11 = gather(grad_flat, i00 + wq + 1)
    fx = fx[..., None]
    fy = fy[..., None]
    g = (g00 * (1 - fx) + g01 * fx) * (1 - fy) + (g10 * (1 - fx) + g11 * fx) * fy
    return _vote(g[..., 0], g[..., 1], inside, angle, config)


def descriptor_histograms_from_levels(level_flat: Float[Array, "B T"], layout: FlatLayout,
                                      octave: Int[Array, "B K"], layer: Int[Array, "B K"],
                                      pos: Float[Array, "B K 2"], sigma_oct: Float[Array, "B K"],
                                      angle: Float[Array, "B K"], valid: Bool[Array, "B K"],
                                      config: SiftConfig) -> Float[Array, "B K D"]:
    """:func:`descriptor_histograms` from the Gaussian levels 1 … S themselves.

    Bilinear interpolation commutes with the central differences, so the interpolated
    gradient at a sample is the difference of the level interpolated one sample either
    side. The 12 level samples around the sample's cell are read as 4 windows of 4 (rows
    y0 − 1 … y0 + 2, columns x0 − 1 … x0 + 2), the gradients of the 4 corners formed from
    them (zero on the level's outermost samples, as ``level_gradients``), then interpolated:
    no gradient buffer of every level is built. Equal to :func:`descriptor_histograms` up
    to float rounding, and differentiable in the levels.

    Args:
        level_flat: ``(B, T)`` flat Gaussian levels 1 … S with a margin of zeros before and
            after (``_detect._flatten_levels``).
        layout: its layout (bases include the margin).
        octave, layer, pos, sigma_oct, angle, valid: as :func:`descriptor_histograms`.
    """
    x0, y0, fx, fy, inside, i00, wq, hq = _grid(layout, octave, layer, pos, sigma_oct, angle,
                                                 valid, config)
    rows = jnp.arange(-1, 3, dtype=jnp.int32).reshape(1, 1, 1, 1, 4)
    p = gather_windows(level_flat, i00[..., None] - 1 + rows * wq[..., None], 4)

    def corner(a: int, c: int):
        yy = y0 + a
        xx = x0 + c
        ok = (yy > 0) & (yy < hq - 1) & (xx > 0) & (xx < wq - 1)
        gx = p[..., 1 + a, 2 + c] - p[..., 1 + a, c]
        gy = p[..., 2 + a, 1 + c] - p[..., a, 1 + c]
        return jnp.where(ok, gx, 0.0), jnp.where(ok, gy, 0.0)

    (gx00, gy00), (gx01, gy01) = corner(0, 0), corner(0, 1)
    (gx10, gy10), (gx11, gy11) = corner(1, 0), corner(1, 1)
    gx = (gx00 * (1 - fx) + gx01 * fx) * (1 - fy) + (gx10 * (1 - fx) + gx11 * fx) * fy
    gy = (gy00 * (1 - fx) + gy01 * fx) * (1 - fy) + (gy10 * (1 - fx) + gy11 * fx) * fy
    return _vote(gx, gy, inside, angle, config)


def _grid(layout, octave, layer, pos, sigma_oct, angle, valid, config: SiftConfig):
    """The rotated sample grid ``(B, K, n, n)``: its cells' top-left samples (x0, y0), the
    bilinear fractions, the inside mask, the flat index of (y0, x0) and the level's W, H."""
    u, _ = spatial_weights(config)
    uu = jnp.asarray(u)
    base, hh, ww = octave_table(layout, octave)
    cell = config.desc_scale_factor * sigma_oct  # (B, K)
    # sample (i = row along keypoint y-axis, j = column along keypoint x-axis)
    cu = uu[None, None, None, :]  # column coordinate (cells)
    ru = uu[None, None, :, None]  # row coordinate (cells)
    sc = (cell * jnp.cos(angle))[..., None, None]
    ss = (cell * jnp.sin(angle))[..., None, None]
    x = pos[..., 0][..., None, None] + cu * sc - ru * ss  # (B, K, n, n)
    y = pos[..., 1][..., None, None] + cu * ss + ru * sc
    x0f = jnp.floor(x)
    y0f = jnp.floor(y)
    fx = x - x0f
    fy = y - y0f
    x0 = x0f.astype(jnp.int32)
    y0 = y0f.astype(jnp.int32)
    wq = ww[..., None, None]
    hq = hh[..., None, None]
    inside = ((x0 >= 0) & (x0 + 1 <= wq - 1) & (y0 >= 0) & (y0 + 1 <= hq - 1)
              & valid[..., None, None])
    x0 = jnp.where(inside, x0, 0)
    y0 = jnp.where(inside, y0, 0)
    i00 = base[..., None, None] + ((layer[..., None, None] - 1) * hq + y0) * wq + x0
    return x0, y0, fx, fy, inside, i00, wq, hq


def _vote(gx, gy, inside, angle, config: SiftConfig):
    """Trilinear votes of the sample gradients ``(B, K, n, n)`` into ``(B, K, d·d·bins)``."""
    d = config.desc_width
    nb = config.desc_bins
    _, w1 = spatial_weights(config)
    w1 = jnp.asarray(w1)
    gx = jnp.where(inside, gx, 0.0)
    gy = jnp.where(inside, gy, 0.0)
    sq = gx * gx + gy * gy
    # |g| as sqrt(sq + ε) − sqrt(ε): equal to sqrt(sq) for any real gradient (ε is far below
    # its last bit) and exactly 0 at 0, with a finite derivative there (sqrt's is infinite:
    # STYLE.md §9). Only the sqrt's result feeds the final subtraction. The usual double
    # ``where`` ended in a select on ``sq > 0``, which XLA fused into the (…, n, bins, n)
    # vote below, recomputing the whole sample grid (sin, cos, floor, bounds,
    # interpolation) once per orientation bin: 8× the work.
    mag = jnp.sqrt(sq + _TINY) - _SQRT_TINY
    theta_g = fast_atan2(gy, gx)
    rel = jnp.mod(angle[..., None, None] - theta_g, 2 * math.pi)
    obin = rel * (nb / (2 * math.pi))
    # Circular tent over the orientation bins, laid out (…, i, o, j) so that the
    # contraction over the sample column j is on the last axis (no transpose of the big
    # intermediate).
    bins = jnp.arange(nb, dtype=jnp.float32).reshape(1, 1, 1, nb, 1)
    dist = jnp.abs(jnp.mod(obin[..., :, None, :] - bins + nb / 2, nb) - nb / 2)
    # ``where``, not ``jnp.maximum``: max's JVP tests ``x == max(x, 0)`` exactly, which fails
    # under jit when XLA recomputes x in differently-rounded fused kernels (see fast_atan2).
    m_o = mag[..., :, None, :] * jnp.where(dist < 1.0, 1.0 - dist, 0.0)  # (B, K, n, nb, n)
    # hist[r, c, o] = Σ_i Σ_j Wr[i, r] Wc[j, c] M[i, o, j]
    a = jnp.einsum("bkioj,jc->bkioc", m_o, w1)
    hist = jnp.einsum("bkioc,ir->bkrco", a, w1)
    b, k = gx.shape[:2]
    return hist.reshape(b, k, d * d * nb)


def normalize_descriptors(hist: Float[Array, "B K D"], config: SiftConfig) -> Float[Array, "B K D"]:
    """L2-normalise, clamp at ``desc_clamp``, renormalise (Lowe §6.1); RootSIFT optional.

    All-zero histograms stay zero. Gradient-safe at zero (double ``where``).
    """
    def l2(v):
        sq = jnp.sum(v * v, axis=-1, keepdims=True)
        ok = sq > _EPS
        return jnp.where(ok, v / jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)

    v = l2(hist)
    v = jnp.where(v > config.desc_clamp, config.desc_clamp, v)  # not jnp.minimum (see the tent above)
    v = l2(v)
    if config.root_sift:
        s1 = jnp.sum(jnp.abs(v), axis=-1, keepdims=True)
        ok = s1 > _EPS
        v = jnp.where(ok, v / jnp.where(ok, s1, 1.0), 0.0)
        pos = v > 0
        v = jnp.where(pos, jnp.sqrt(jnp.where(pos, v, 1.0)), 0.0)
    return v

