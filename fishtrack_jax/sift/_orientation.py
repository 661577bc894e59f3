"""Gradients of the Gaussian levels and orientation assignment (thesis §3.2.3, eq. 3.14).

Gradients are OpenCV's pixel differences on the Gaussian level of the keypoint's layer:
gx = f(x + 1, y) − f(x − 1, y), gy = f(x, y + 1) − f(x, y − 1) (y down), zero on the outermost
samples. The orientation histogram of a keypoint at integer octave sample (c, r) collects,
over the integer offsets |i|, |j| ≤ round(4.5 σ_oct), the magnitudes weighted by a Gaussian
of σ = 1.5 σ_oct, each into bin round(36 θ / 2π) (hard, as OpenCV; a scatter-add), is
smoothed circularly by [1 4 6 4 1]/16, and every local peak ≥ 0.8 × the maximum gives an
orientation, refined by a parabola through the peak and its neighbours.

Angle convention: θ = atan2(gy, gx) in the y-down pixel frame, so θ grows clockwise on the
screen. OpenCV's ``KeyPoint.angle`` (degrees, 360 − its y-up bin angle) is the same angle:
θ = radians(angle).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Bool, Float, Int

from fishtrack.core.config.sift import SiftConfig

from ._flat import FlatLayout, gather, gather_windows, octave_table
from ._math import fast_atan2

__all__ = ["gradient_levels", "level_gradients", "orientation_histograms",
           "orientation_histograms_from_levels", "orientation_peaks"]


def gradient_levels(gaussians: list[Float[Array, "B L Ho Wo"]],
                    config: SiftConfig) -> list[Float[Array, "B S Ho Wo 2"]]:
    """(gx, gy) of Gaussian levels 1 … S of every octave, ``(B, S, H_o, W_o, 2)``."""
    s = config.n_scales_per_octave
    return [level_gradients(g[:, 1:s + 1]) for g in gaussians]


def level_gradients(f: Float[Array, "B S Ho Wo"]) -> Float[Array, "B S Ho Wo 2"]:
    """(gx, gy) of a stack of Gaussian levels, zero on the outermost rows and columns."""
    gx = jnp.pad(f[..., :, 2:] - f[..., :, :-2], ((0, 0), (0, 0), (0, 0), (1, 1)))
    gy = jnp.pad(f[..., 2:, :] - f[..., :-2, :], ((0, 0), (0, 0), (1, 1), (0, 0)))
    # Zero on the outermost rows/cols (OpenCV skips those samples).
    gx = gx.at[..., 0, :].set(0.0).at[..., -1, :].set(0.0)
    gy = gy.at[..., :, 0].set(0.0).at[..., :, -1].set(0.0)
    return jnp.stack([gx, gy], axis=-1)


def max_octave_sigma(config: SiftConfig) -> float:
    """Largest σ in octave samples a keypoint can have (layer S, offset +0.5)."""
    s = config.n_scales_per_octave
    return config.sigma0 * 2.0 ** ((s + 0.5) / s)


def orientation_histograms(grad_flat: Float[Array, "B T 2"], layout: FlatLayout,
                           octave: Int[Array, "B K"], layer: Int[Array, "B K"],
                           row: Int[Array, "B K"], col: Int[Array, "B K"],
                           sigma_oct: Float[Array, "B K"], valid: Bool[Array, "B K"],
                           config: SiftConfig) -> Float[Array, "B K N"]:
    """Smoothed orientation histograms ``(B, K, ori_bins)`` (§3.2.3).

    Args:
        grad_flat: ``(B, T, 2)`` flat gradients of levels 1 … S (``gradient_levels``).
        layout: its layout.
        octave, layer, row, col: ``(B, K)`` int keypoint samples (layer 1 … S).
        sigma_oct: ``(B, K)`` keypoint σ in octave samples.
        valid: ``(B, K)``; invalid slots get all-zero histograms.
    """
    rmax = _radius_max(config)
    d = np.arange(-rmax, rmax + 1)
    di, dj = [a.reshape(-1) for a in np.meshgrid(d, d, indexing="ij")]  # (P,) row, col
    di = jnp.asarray(di, jnp.int32)[None, None]  # (1, 1, P)
    dj = jnp.asarray(dj, jnp.int32)[None, None]
    base, hh, ww = octave_table(layout, octave)
    y = row[..., None] + di
    x = col[..., None] + dj
    inside = _inside(di, dj, y, x, hh[..., None], ww[..., None], sigma_oct[..., None],
                     valid[..., None], config)
    idx = base[..., None] + ((layer[..., None] - 1) * hh[..., None] + y) * ww[..., None] + x
    g = gather(grad_flat, jnp.where(inside, idx, 0))  # (B, K, P, 2)
    return _histogram(g[..., 0], g[..., 1], di, dj, inside, sigma_oct[..., None], config)


def orientation_histograms_from_levels(level_flat: Float[Array, "B T"], layout: FlatLayout,
                                       octave: Int[Array, "B K"], layer: Int[Array, "B K"],
                                       row: Int[Array, "B K"], col: Int[Array, "B K"],
                                       sigma_oct: Float[Array, "B K"],
                                       valid: Bool[Array, "B K"],
                                       config: SiftConfig) -> Float[Array, "B K N"]:
    """:func:`orientation_histograms` from the Gaussian levels 1 … S themselves.

    The detector's form: each keypoint's square patch is read as one window per row
    (``gather_windows``) and differenced in place, so no gradient buffer of every level is
    built (that buffer cost more than all the histograms on a 640×480 frame). Equal to
    :func:`orientation_histograms` on ``gradient_levels`` of the same levels, bit for bit.

    Args:
        level_flat: ``(B, T)`` flat Gaussian levels 1 … S, with a margin of at least
            ``round(ori_radius_factor · σ_max) + 2`` samples before and after the levels
            (``_detect._flatten_levels``).
        layout: its layout (bases include the margin).
        octave, layer, row, col, sigma_oct, valid: as :func:`orientation_histograms`.
    """
    rmax = _radius_max(config)
    n = 2 * rmax + 3  # the patch, one sample wider on each side for the differences
    base, hh, ww = octave_table(layout, octave)
    d = np.arange(-rmax - 1, rmax + 2)
    rows = jnp.asarray(d, jnp.int32)[None, None, :]
    starts = (base[..., None] + ((layer[..., None] - 1) * hh[..., None] + row[..., None] + rows)
              * ww[..., None] + col[..., None] - (rmax + 1))
    patch = gather_windows(level_flat, jnp.where(valid[..., None], starts, base[..., None]), n)
    gx = patch[..., 1:-1, 2:] - patch[..., 1:-1, :-2]  # (B, K, 2r + 1, 2r + 1)
    gy = patch[..., 2:, 1:-1] - patch[..., :-2, 1:-1]
    di = jnp.asarray(d[1:-1], jnp.int32).reshape(1, 1, -1, 1)
    dj = jnp.asarray(d[1:-1], jnp.int32).reshape(1, 1, 1, -1)
    e = (Ellipsis, None, None)
    inside = _inside(di, dj, row[e] + di, col[e] + dj, hh[e], ww[e], sigma_oct[e], valid[e],
                     config)
    return _histogram(gx, gy, di, dj, inside, sigma_oct[e], config)


def _radius_max(config: SiftConfig) -> int:
    return int(math.ceil(config.ori_radius_factor * max_octave_sigma(config)))


def _inside(di, dj, y, x, h, w, sigma_oct, valid, config):
    """Samples within the keypoint's radius and off the level's outermost rows/columns."""
    radius = jnp.round(config.ori_radius_factor * sigma_oct).astype(jnp.int32)
    return ((jnp.abs(di) <= radius) & (jnp.abs(dj) <= radius)
            & (y > 0) & (y < h - 1) & (x > 0) & (x < w - 1) & valid)


def _histogram(gx, gy, di, dj, inside, sigma_oct, config: SiftConfig):
    """Gaussian-weighted magnitude votes into hard bins (a scatter-add), then smoothing.

    ``gx``, ``gy``, ``inside``: ``(B, K, …)`` samples at integer offsets ``di``, ``dj``
    (broadcastable); ``sigma_oct`` broadcastable to them. Returns ``(B, K, ori_bins)``.
    """
    nb = config.ori_bins
    b, k = gx.shape[:2]
    mag = jnp.sqrt(gx * gx + gy * gy)
    theta = fast_atan2(gy, gx)
    sig = config.ori_sigma_factor * sigma_oct
    wgt = jnp.exp(-(di * di + dj * dj).astype(jnp.float32) / (2.0 * sig * sig))
    wgt = jnp.where(inside, wgt * mag, 0.0)
    bins = jnp.round(theta * (nb / (2 * math.pi))).astype(jnp.int32) % nb
    slot = jnp.arange(b * k, dtype=jnp.int32).reshape((b, k) + (1,) * (gx.ndim - 2))
    seg = (slot * nb + bins).reshape(-1)
    hist = jax.ops.segment_sum(wgt.reshape(-1), seg, num_segments=b * k * nb)
    hist = hist.reshape(b, k, nb)
    for _ in range(config.ori_smooth_passes):
        hist = ((jnp.roll(hist, 2, -1) + jnp.roll(hist, -2, -1)) * (1.0 / 16.0)
                + (jnp.roll(hist, 1, -1) + jnp.roll(hist, -1, -1)) * (4.0 / 16.0)
                + hist * (6.0 / 16.0))
    return hist


def orientation_peaks(hist: Float[Array, "B K N"], config: SiftConfig
                      ) -> tuple[Float[Array, "B K P"], Bool[Array, "B K P"]]:
    """Dominant orientations: up to ``max_orientations`` peaks ≥ ratio × max per histogram.

    Returns:
        angle: ``(B, K, P)`` radians in [0, 2π), y-down frame (parabolic interpolation).
        ok: ``(B, K, P)`` bool; peaks ordered by height, ties by bin index.
    """
    nb = config.ori_bins
    left = jnp.roll(hist, 1, -1)
    right = jnp.roll(hist, -1, -1)
    hmax = jnp.max(hist, axis=-1, keepdims=True)
    peak = (hist > left) & (hist > right) & (hist >= config.ori_peak_ratio * hmax) & (hmax > 0)
    p = min(config.max_orientations, nb)
    score = jnp.where(peak, hist, -jnp.inf)
    top, j = lax.top_k(score, p)
    ok = jnp.isfinite(top)
    hl = jnp.take_along_axis(left, j, -1)
    hr = jnp.take_along_axis(right, j, -1)
    hc = jnp.take_along_axis(hist, j, -1)
    den = hl - 2 * hc + hr
    den = jnp.where(ok & (den != 0), den, -1.0)
    bin_ = j.astype(jnp.float32) + 0.5 * (hl - hr) / den
    bin_ = jnp.mod(bin_, nb)
    angle = jnp.mod(bin_ * (2 * math.pi / nb), 2 * math.pi)
    return jnp.where(ok, angle, 0.0), ok
