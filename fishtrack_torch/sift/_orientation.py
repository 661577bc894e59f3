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

from fishtrack.core.config.sift import SiftConfig

from ._flat import FlatLayout, flat_buffer, layout_of, octave_table
from ._math import fast_atan2, safe_sqrt

__all__ = ["gradient_levels", "gradient_buffer", "gradient_planes", "plane_reader",
           "max_octave_sigma", "histograms_from_planes",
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


def gradient_buffer(gaussians: list[torch.Tensor], config: SiftConfig
                    ) -> tuple[torch.Tensor, FlatLayout]:
    """:func:`gradient_levels` written straight into flat gx and gy planes ``(2, B, T)``.

    Same numbers (the same two subtractions, zero on the outermost samples) and the same
    per-frame layout as ``flatten_octaves(gradient_levels(...))``, without the stacking and
    concatenation copies. Planes rather than (gx, gy) pairs: the samplers then read and
    interpolate contiguous float tensors (arithmetic on interleaved pairs with broadcast
    weights ran 7× slower per element here, and the pair writes are strided).
    """
    if torch.is_grad_enabled() and gaussians[0].requires_grad:
        # out= is not differentiable: build the levels, then concatenate.
        levels = gradient_levels(gaussians, config)
        b = levels[0].shape[0]
        return (torch.cat([g.movedim(-1, 0).reshape(2, b, -1) for g in levels], 2),
                layout_of([tuple(g.shape[1:4]) for g in levels]))
    s = config.n_scales_per_octave
    b = gaussians[0].shape[0]
    shapes = [(s,) + tuple(g.shape[2:]) for g in gaussians]
    planes, views, layout = flat_buffer(b, shapes, gaussians[0], leading=(2,))
    for g, v in zip(gaussians, views):
        f = g[:, 1:s + 1]
        torch.sub(f[..., 1:-1, 2:], f[..., 1:-1, :-2], out=v[0, ..., 1:-1, 1:-1])
        torch.sub(f[..., 2:, 1:-1], f[..., :-2, 1:-1], out=v[1, ..., 1:-1, 1:-1])
        # OpenCV skips the outermost samples: zero gradients there.
        v[..., 0, :] = 0
        v[..., -1, :] = 0
        v[..., :, 0] = 0
        v[..., :, -1] = 0
    return planes, layout


def gradient_planes(grad_flat: torch.Tensor) -> torch.Tensor:
    """A flat ``(B, T, 2)`` gradient buffer (the JAX twin's layout) as ``(2, B, T)``."""
    return grad_flat.permute(2, 0, 1).contiguous()


def plane_reader(planes: torch.Tensor):
    """Reader of ``(2, B, T)`` gradient planes at global indices ``frame·T + idx``.

    Returns ``read(gidx) -> (gx, gy)``, each shaped like ``gidx``: two 1-D
    ``index_select``s (faster than ``take`` or a (frame, index) gather here; differentiable).
    Indices must lie in [0, B·T) (the callers mask their samples).
    """
    px = planes[0].reshape(-1)
    py = planes[1].reshape(-1)

    def read(gidx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        i = gidx.reshape(-1)
        return px.index_select(0, i).view(gidx.shape), py.index_select(0, i).view(gidx.shape)

    return read


def max_octave_sigma(config: SiftConfig) -> float:
    """Largest σ in octave samples a keypoint can have (layer S, offset +0.5)."""
    s = config.n_scales_per_octave
    return config.sigma0 * 2.0 ** ((s + 0.5) / s)


def _histograms_compact(read, t: int, layout: FlatLayout, frame, octave, layer, row, col,
                        sigma_oct, config: SiftConfig) -> torch.Tensor:
    """Smoothed histograms ``(N, ori_bins)`` of N keypoints (frame index per keypoint).

    Keypoints are grouped by window radius (round(4.5 σ_oct): about 9 values, a loop over
    groups, not keypoints) and each group's (2r + 1)² windows are computed densely, the
    samples outside the image interior masked to weight 0. A compacted list of the
    inside samples (``nonzero`` over the largest window) needed six gathers per sample and
    was slower. The histogram sums stay in (keypoint, offset) raster order, and masked
    samples add exact zeros, so the sums are those over the inside samples alone.
    """
    nb = config.ori_bins
    dev = row.device
    n = row.shape[0]
    base, hh, ww = octave_table(layout, octave)
    radius = torch.round(config.ori_radius_factor * sigma_oct.detach()).long()
    start = frame * t + base + ((layer - 1) * hh + row) * ww + col  # window centre
    sig2 = 2.0 * (config.ori_sigma_factor * sigma_oct) ** 2
    hist = sigma_oct.new_zeros(n * nb)
    for rad in torch.unique(radius).tolist():
        sel = (radius == rad).nonzero().squeeze(1)
        d = torch.arange(-rad, rad + 1, device=dev)
        rs, cs = row[sel][:, None] + d, col[sel][:, None] + d  # (G, D)
        hs, ws = hh[sel][:, None], ww[sel][:, None]
        inside = (((rs > 0) & (rs < hs - 1))[:, :, None]
                  & ((cs > 0) & (cs < ws - 1))[:, None, :])  # (G, D, D)
        st = start[sel][:, None, None]
        idx = torch.where(inside, st + d[None, :, None] * ws[:, :, None] + d, st)
        gx, gy = read(idx)
        mag = safe_sqrt(gx * gx + gy * gy)
        theta = fast_atan2(gy, gx)
        r2 = (d[:, None] * d[:, None] + d * d).to(gx.dtype)  # (D, D)
        wgt = torch.exp(-r2 / sig2[sel][:, None, None]) * mag
        wgt = torch.where(inside, wgt, torch.zeros_like(wgt))
        # round(θ·nb/2π) is in [−nb/2, nb/2] (θ in (−π, π]): ``% nb`` is one wrap of
        # the negatives (int64 ``%`` divides per element)
        bins = torch.round(theta.detach() * (nb / (2 * math.pi)))
        bins = torch.where(bins < 0, bins + nb, bins).long()
        hist = hist.index_add(0, (sel[:, None, None] * nb + bins).reshape(-1), wgt.reshape(-1))
    hist = hist.reshape(n, nb)
    for _ in range(config.ori_smooth_passes):
        hist = ((torch.roll(hist, 2, -1) + torch.roll(hist, -2, -1)) * (1.0 / 16.0)
                + (torch.roll(hist, 1, -1) + torch.roll(hist, -1, -1)) * (4.0 / 16.0)
                + hist * (6.0 / 16.0))
    return hist


def orientation_histograms(grad_flat: torch.Tensor, layout: FlatLayout, octave: torch.Tensor,
                           layer: torch.Tensor, row: torch.Tensor, col: torch.Tensor,
                           sigma_oct: torch.Tensor, valid: torch.Tensor, config: SiftConfig
                           ) -> torch.Tensor:
    """Smoothed orientation histograms ``(B, K, ori_bins)`` (§3.2.3).

    Args:
        grad_flat: ``(B, T, 2)`` flat gradients of levels 1 … S
            (``flatten_octaves(gradient_levels(...))``, the JAX twin's layout).
        layout: its layout.
        octave, layer, row, col: ``(B, K)`` int keypoint samples (layer 1 … S).
        sigma_oct: ``(B, K)`` keypoint σ in octave samples.
        valid: ``(B, K)``; invalid slots get all-zero histograms.
    """
    return histograms_from_planes(gradient_planes(grad_flat), layout, octave, layer, row,
                                  col, sigma_oct, valid, config)


def histograms_from_planes(planes: torch.Tensor, layout: FlatLayout, octave: torch.Tensor,
                           layer: torch.Tensor, row: torch.Tensor, col: torch.Tensor,
                           sigma_oct: torch.Tensor, valid: torch.Tensor, config: SiftConfig
                           ) -> torch.Tensor:
    """:func:`orientation_histograms` on ``(2, B, T)`` planes (``gradient_buffer``)."""
    b, k = row.shape
    fr, slot = valid.nonzero(as_tuple=True)
    hist = sigma_oct.new_zeros((b, k, config.ori_bins))
    if fr.numel():
        hist = hist.index_put((fr, slot), _histograms_compact(
            plane_reader(planes), planes.shape[2], layout, fr, octave[fr, slot],
            layer[fr, slot], row[fr, slot], col[fr, slot], sigma_oct[fr, slot], config))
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
