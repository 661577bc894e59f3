"""Gradients of the Gaussian levels and orientation assignment in PyTorch (thesis §3.2.3).

Twin of :mod:`fishtrack_jax.sift._orientation`. Written here rather than taken from kornia:
``kornia.feature.PatchDominantGradientOrientation`` resamples a patch, soft-bins into a
differently smoothed histogram and returns one orientation per keypoint, while Lowe (and the
thesis) keep every peak ≥ 80 % of the maximum as its own keypoint.

Gradients are pixel differences on the Gaussian level of the keypoint's layer,
gx = f(x + 1, y) − f(x − 1, y), gy = f(x, y + 1) − f(x, y − 1) (y down), zero on the outermost
samples. The histogram of a keypoint at integer octave sample (c, r) collects, over integer
offsets |i|, |j| ≤ round(4.5 σ_oct), magnitudes weighted by a Gaussian of σ = 1.5 σ_oct,
each into bin round(36 θ / 2π) (a scatter-add), is smoothed circularly by [1 4 6 4 1]/16, and
every local peak ≥ 0.8 × the maximum gives an orientation refined by a parabola.

Only the valid keypoints are processed (a compacted list over the whole batch): torch runs
eagerly, so this saves the work on padding slots without changing any output.

Angle convention: θ = atan2(gy, gx) in the y-down pixel frame (= OpenCV ``KeyPoint.angle``).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from fishtrack.config.sift import SiftConfig

from ._flat import FlatLayout, gather_rows
from ._math import fast_atan2

__all__ = ["gradient_levels", "gradient_sampler", "buffer_sampler", "max_octave_sigma",
           "orientation_histograms", "orientation_peaks"]


def gradient_levels(gaussians: list[torch.Tensor], config: SiftConfig) -> list[torch.Tensor]:
    """(gx, gy) of Gaussian levels 1 … S of every octave, ``(B, S, H_o, W_o, 2)``."""
    s = config.n_scales_per_octave
    out = []
    for g in gaussians:
        f = g[:, 1:s + 1]
        gx = torch.zeros_like(f)
        gy = torch.zeros_like(f)
        # Zero on the outermost rows/cols (OpenCV skips those samples).
        gx[..., 1:-1, 1:-1] = f[..., 1:-1, 2:] - f[..., 1:-1, :-2]
        gy[..., 1:-1, 1:-1] = f[..., 2:, 1:-1] - f[..., :-2, 1:-1]
        out.append(torch.stack([gx, gy], dim=-1))
    return out


def gradient_sampler(gauss_flat: torch.Tensor):
    """Gradients on demand from a flat buffer of Gaussian levels 1 … S (not precomputed).

    Returns ``grad(frame, idx, x, y, w, h) -> (gx, gy)``: the pixel differences of
    :func:`gradient_levels` at flat sample indices ``idx`` (frame ``frame``, octave sample
    (x, y) of a ``h × w`` level), zero on the outermost samples. Same numbers as gathering
    from ``gradient_levels`` (the same two subtractions), but only at the samples that the
    orientation windows and descriptor grids touch: building and flattening the gradient
    images took about a sixth of the time per 640×480 frame. The buffer is read as one 1-D tensor
    with a zero margin, so the four neighbour reads are plain ``take``s (no clamping).
    """
    b, t = gauss_flat.shape[:2]
    margin = t  # ≥ any level width: idx ± w stays inside the padded buffer
    flat1d = torch.cat([gauss_flat.new_zeros(margin), gauss_flat.reshape(-1),
                        gauss_flat.new_zeros(margin)])

    def grad(frame, idx, x, y, w, h):
        interior = (x > 0) & (x < w - 1) & (y > 0) & (y < h - 1)
        fr = frame.reshape(frame.shape + (1,) * (idx.ndim - frame.ndim))
        gi = torch.where(interior, idx, torch.zeros_like(idx)) + fr * t + margin
        gx = flat1d.take(gi + 1) - flat1d.take(gi - 1)
        gy = flat1d.take(gi + w) - flat1d.take(gi - w)
        zero = torch.zeros_like(gx)
        return torch.where(interior, gx, zero), torch.where(interior, gy, zero)

    return grad


def buffer_sampler(grad_flat: torch.Tensor):
    """``grad(frame, idx, …)`` reading a precomputed flat ``(B, T, 2)`` gradient buffer."""
    def grad(frame, idx, x, y, w, h):
        g = gather_rows(grad_flat, frame, idx)
        return g[..., 0], g[..., 1]

    return grad


def max_octave_sigma(config: SiftConfig) -> float:
    """Largest σ in octave samples a keypoint can have (layer S, offset +0.5)."""
    s = config.n_scales_per_octave
    return config.sigma0 * 2.0 ** ((s + 0.5) / s)


def _histograms_compact(grad, layout: FlatLayout, frame, octave, layer, row, col,
                        sigma_oct, config: SiftConfig) -> torch.Tensor:
    """Smoothed histograms ``(N, ori_bins)`` of N keypoints (frame index per keypoint)."""
    nb = config.ori_bins
    dev = row.device
    rmax = int(math.ceil(config.ori_radius_factor * max_octave_sigma(config)))
    d = np.arange(-rmax, rmax + 1)
    di, dj = [torch.as_tensor(a.reshape(-1), device=dev)
              for a in np.meshgrid(d, d, indexing="ij")]  # (P,) row, col offsets
    base, hh, ww = layout.table(octave)
    radius = torch.round(config.ori_radius_factor * sigma_oct.detach()).long()
    y = row[:, None] + di
    x = col[:, None] + dj
    inside = ((di.abs() <= radius[:, None]) & (dj.abs() <= radius[:, None])
              & (y > 0) & (y < hh[:, None] - 1) & (x > 0) & (x < ww[:, None] - 1))
    # Only the window samples inside the keypoint's radius and the image are computed (a
    # compacted list in (keypoint, offset) raster order, so the index_add sums in the same
    # order as over the full window: skipped samples would add exact zeros).
    kp, p = inside.nonzero(as_tuple=True)
    yk, xk = y[kp, p], x[kp, p]
    hk, wk = hh[kp], ww[kp]
    idx = base[kp] + ((layer[kp] - 1) * hk + yk) * wk + xk
    gx, gy = grad(frame[kp], idx, xk, yk, wk, hk)  # (M,) each
    sq = gx * gx + gy * gy
    nz = sq > 0  # double-where: sqrt's gradient is infinite at 0
    mag = torch.where(nz, torch.sqrt(torch.where(nz, sq, torch.ones_like(sq))),
                      torch.zeros_like(sq))
    theta = fast_atan2(gy, gx)
    sig = config.ori_sigma_factor * sigma_oct
    r2 = (di * di + dj * dj).to(gx.dtype)[p]
    wgt = torch.exp(-r2 / (2.0 * sig * sig)[kp]) * mag
    bins = torch.round(theta.detach() * (nb / (2 * math.pi))).long() % nb
    n = row.shape[0]
    hist = gx.new_zeros(n * nb).index_add(0, kp * nb + bins, wgt).reshape(n, nb)
    for _ in range(config.ori_smooth_passes):
        hist = ((torch.roll(hist, 2, -1) + torch.roll(hist, -2, -1)) * (1.0 / 16.0)
                + (torch.roll(hist, 1, -1) + torch.roll(hist, -1, -1)) * (4.0 / 16.0)
                + hist * (6.0 / 16.0))
    return hist


def orientation_histograms(grad_flat: torch.Tensor, layout: FlatLayout, octave: torch.Tensor,
                           layer: torch.Tensor, row: torch.Tensor, col: torch.Tensor,
                           sigma_oct: torch.Tensor, valid: torch.Tensor, config: SiftConfig,
                           *, sampler=None) -> torch.Tensor:
    """Smoothed orientation histograms ``(B, K, ori_bins)`` (§3.2.3).

    Args:
        grad_flat: ``(B, T, 2)`` flat gradients of levels 1 … S (``gradient_levels``).
        layout: its layout.
        octave, layer, row, col: ``(B, K)`` int keypoint samples (layer 1 … S).
        sigma_oct: ``(B, K)`` keypoint σ in octave samples.
        valid: ``(B, K)``; invalid slots get all-zero histograms.
        sampler: optional ``grad(frame, idx, x, y, w, h)`` replacing reads of ``grad_flat``
            (the pipeline passes :func:`gradient_sampler` over the Gaussian levels).
    """
    grad = sampler if sampler is not None else buffer_sampler(grad_flat)
    b, k = row.shape
    fr, slot = valid.nonzero(as_tuple=True)
    hist = sigma_oct.new_zeros((b, k, config.ori_bins))
    if fr.numel():
        hist = hist.index_put((fr, slot), _histograms_compact(
            grad, layout, fr, octave[fr, slot], layer[fr, slot], row[fr, slot], col[fr, slot],
            sigma_oct[fr, slot], config))
    return hist


def orientation_peaks(hist: torch.Tensor, config: SiftConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Dominant orientations: up to ``max_orientations`` peaks ≥ ratio × max per histogram.

    Returns:
        angle: ``(B, K, P)`` radians in [0, 2π), y-down frame (parabolic interpolation).
        ok: ``(B, K, P)`` bool; peaks ordered by height, ties by bin index (a stable sort,
        as XLA's ``top_k``; ``torch.topk`` does not promise an order among ties).
    """
    nb = config.ori_bins
    left = torch.roll(hist, 1, -1)
    right = torch.roll(hist, -1, -1)
    hmax = torch.amax(hist, dim=-1, keepdim=True)
    peak = (hist > left) & (hist > right) & (hist >= config.ori_peak_ratio * hmax) & (hmax > 0)
    p = min(config.max_orientations, nb)
    score = torch.where(peak, hist.detach(), torch.full_like(hist, -math.inf))
    j = torch.argsort(-score, dim=-1, stable=True)[..., :p]
    top = torch.gather(score, -1, j)
    ok = torch.isfinite(top)
    hl = torch.gather(left, -1, j)
    hr = torch.gather(right, -1, j)
    hc = torch.gather(hist, -1, j)
    den = hl - 2 * hc + hr
    den = torch.where(ok & (den != 0), den, -torch.ones_like(den))
    bin_ = j.to(hist.dtype) + 0.5 * (hl - hr) / den
    bin_ = torch.remainder(bin_, nb)
    angle = torch.remainder(bin_ * (2 * math.pi / nb), 2 * math.pi)
    return torch.where(ok, angle, torch.zeros_like(angle)), ok
