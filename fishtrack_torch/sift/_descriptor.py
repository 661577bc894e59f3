"""128-d SIFT descriptors in PyTorch (thesis §3.2.4; Lowe 2004 §6.1) on a rotated grid.

Twin of :mod:`fishtrack_jax.sift._descriptor`, written here rather than taken from kornia:
``kornia.feature.SIFTDescriptor`` describes pre-extracted, resampled 32×32 patches with
its own (square, unrotated-bin) weighting, which neither matches OpenCV/Lowe numerically nor
lets the image gradient flow through the sampling positions the way this does.

The descriptor of a keypoint at octave position p, σ_oct and orientation θ covers
(d + 1) × (d + 1) cells of width w = 3 σ_oct in the keypoint frame (x-axis along θ). It is
integrated on a fixed grid of ``m = desc_samples_per_cell`` samples per cell side: at each
sample the gradient (gx, gy) is interpolated bilinearly from the keypoint's Gaussian level,
its orientation taken relative to θ, and its magnitude votes trilinearly: tent weights into
the 2 nearest cells along each spatial axis and the 2 nearest of the 8 orientation bins,
times a Gaussian window of σ = d/2 cells. Because the grid is fixed in keypoint units the
spatial tent × Gaussian weights are one constant (n, d) matrix per axis, and the trilinear
soft vote is two scatter-adds over the orientation bins and two small contractions over
the spatial axes (no Python loop).

Layout (OpenCV's): index (r·d + c)·bins + o. Then L2-normalise, clamp at ``desc_clamp``,
renormalise (optionally RootSIFT). Differentiable in the image (autograd).
"""

from __future__ import annotations

import math

import torch

from fishtrack.core.config.sift import SiftConfig
from fishtrack.core.plans import spatial_weights  # shared static plan

from ._flat import FlatLayout, octave_table
from ._math import fast_atan2, safe_sqrt
from ._orientation import gradient_planes, plane_reader

__all__ = ["spatial_weights", "descriptor_histograms", "histograms_from_planes",
           "normalize_descriptors"]

_EPS = 1e-12
# Keypoints per chunk of the (N, n, bins, n) intermediate (about 13 k floats each).
_CHUNK = 512


def _mod_2pi(a: torch.Tensor) -> torch.Tensor:
    """``torch.remainder(a, 2π)`` for a in (−2π, 4π), bit for bit, without ``fmod``.

    In that range fmod(a, 2π) is a, or a − 2π (exact, Sterbenz), so remainder is a + 2π for
    a < 0, a − 2π for a ≥ 2π, else a; the compares are several times cheaper than fmod.
    Here a = θ_keypoint − θ_gradient with θ_keypoint in [0, 2π], θ_gradient in [−π, π].
    """
    two_pi = 2 * math.pi
    return torch.where(a < 0, a + two_pi, torch.where(a >= two_pi, a - two_pi, a))


def _histograms_compact(read, t: int, layout: FlatLayout, frame, octave, layer, pos,
                        sigma_oct, angle, config: SiftConfig) -> torch.Tensor:
    """Raw histograms ``(N, d·d·bins)`` of N keypoints (frame index per keypoint)."""
    d = config.desc_width
    nb = config.desc_bins
    dt = pos.dtype
    dev = pos.device
    u, w1 = spatial_weights(config)
    uu = torch.as_tensor(u, dtype=dt, device=dev)
    w1 = torch.as_tensor(w1, dtype=dt, device=dev)
    base, hh, ww = octave_table(layout, octave)
    cell = config.desc_scale_factor * sigma_oct  # (N,)
    cos_t = torch.cos(angle)
    sin_t = torch.sin(angle)
    cu = uu[None, None, :]  # column coordinate (cells)
    ru = uu[None, :, None]  # row coordinate (cells)
    sc = (cell * cos_t)[:, None, None]
    ss = (cell * sin_t)[:, None, None]
    x = pos[:, 0, None, None] + cu * sc - ru * ss  # (N, n, n)
    y = pos[:, 1, None, None] + cu * ss + ru * sc
    x0f = torch.floor(x.detach())
    y0f = torch.floor(y.detach())
    fx = x - x0f
    fy = y - y0f
    wq = ww[:, None, None]
    inside = ((x0f >= 0) & (x0f <= (wq - 2)) & (y0f >= 0) & (y0f <= (hh[:, None, None] - 2)))
    # global buffer index of corner (x0, y0); outside samples read the level's first sample
    # (their magnitude is masked to zero below)
    start = (frame * t + base + (layer - 1) * hh * ww)[:, None, None]
    i00 = torch.where(inside, start + y0f.long() * wq + x0f.long(), start)
    gx00, gy00 = read(i00)
    gx01, gy01 = read(i00 + 1)
    gx10, gy10 = read(i00 + wq)
    gx11, gy11 = read(i00 + (wq + 1))
    ofx, ofy = 1 - fx, 1 - fy
    gx = (gx00 * ofx + gx01 * fx) * ofy + (gx10 * ofx + gx11 * fx) * fy
    gy = (gy00 * ofx + gy01 * fx) * ofy + (gy10 * ofx + gy11 * fx) * fy
    mag = safe_sqrt(gx * gx + gy * gy)
    mag = torch.where(inside, mag, torch.zeros_like(mag))
    theta_g = fast_atan2(gy, gx)
    # the keypoint angle wrapped to [0, 2π) first (a no-op for detected keypoints; callers
    # of compute_descriptors may pass any angle) keeps the difference in _mod_2pi's range
    rel = _mod_2pi(torch.remainder(angle, 2 * math.pi)[:, None, None] - theta_g)
    obin = rel * (nb / (2 * math.pi))
    # Linear (circular) vote into the 2 nearest orientation bins, laid out (N, i, o, j) for
    # the contraction over j: two scatter-adds into zeros instead of evaluating the tent on
    # all 8 bins (the JAX twin's form; equal up to rounding, 3× less work here).
    o0f = torch.floor(obin.detach())
    fo = obin - o0f
    # o0f is in [0, nb] (rel may round up to 2π): the wraps of ``% nb`` as two compares
    # (int64 ``%`` is a division per element, the slowest op of this stage)
    o0 = torch.where(o0f >= nb, o0f - nb, o0f).long()
    o1 = torch.where(o0 >= nb - 1, o0 - (nb - 1), o0 + 1)
    m_o = mag.new_zeros(mag.shape[:2] + (nb,) + mag.shape[2:])  # (N, n, nb, n)
    # o1 ≠ o0 when nb > 1, so each vote has its own slot and a plain scatter into zeros
    # gives the same numbers as scatter_add (2× faster here).
    put = m_o.scatter if nb > 1 else m_o.scatter_add
    m_o = put(2, o0[:, :, None, :], (mag * (1 - fo))[:, :, None, :])
    put = m_o.scatter if nb > 1 else m_o.scatter_add
    m_o = put(2, o1[:, :, None, :], (mag * fo)[:, :, None, :])
    # hist[r, c, o] = Σ_i Σ_j Wr[i, r] Wc[j, c] M[i, o, j]
    a = torch.matmul(m_o, w1)  # (N, n, nb, d): contraction over the column j
    hist = torch.einsum("nioc,ir->nrco", a, w1)
    return hist.reshape(-1, d * d * nb)


def descriptor_histograms(grad_flat: torch.Tensor, layout: FlatLayout, octave: torch.Tensor,
                          layer: torch.Tensor, pos: torch.Tensor, sigma_oct: torch.Tensor,
                          angle: torch.Tensor, valid: torch.Tensor, config: SiftConfig
                          ) -> torch.Tensor:
    """Raw (unnormalised) descriptor histograms ``(B, K, d·d·bins)``.

    Args:
        grad_flat: ``(B, T, 2)`` flat gradients of Gaussian levels 1 … S
            (``flatten_octaves(gradient_levels(...))``, the JAX twin's layout).
        layout: its layout.
        octave, layer: ``(B, K)`` int, layer 1 … S.
        pos: ``(B, K, 2)`` float (x, y) in octave samples.
        sigma_oct: ``(B, K)`` σ in octave samples.
        angle: ``(B, K)`` orientation θ, radians, y-down frame.
        valid: ``(B, K)``; invalid slots give zeros.
    """
    return histograms_from_planes(gradient_planes(grad_flat), layout, octave, layer, pos,
                                  sigma_oct, angle, valid, config)


def histograms_from_planes(planes: torch.Tensor, layout: FlatLayout, octave: torch.Tensor,
                           layer: torch.Tensor, pos: torch.Tensor, sigma_oct: torch.Tensor,
                           angle: torch.Tensor, valid: torch.Tensor, config: SiftConfig
                           ) -> torch.Tensor:
    """:func:`descriptor_histograms` on ``(2, B, T)`` planes (``gradient_buffer``).

    Only valid slots are computed, in chunks of ``_CHUNK`` keypoints (bounds memory; the
    loop is over chunks).
    """
    read = plane_reader(planes)
    t = planes.shape[2]
    b, k = valid.shape
    dsize = config.descriptor_size
    fr, slot = valid.nonzero(as_tuple=True)
    out = pos.new_zeros((b, k, dsize))
    parts = []
    for s0 in range(0, fr.shape[0], _CHUNK):
        f, sl = fr[s0:s0 + _CHUNK], slot[s0:s0 + _CHUNK]
        parts.append(_histograms_compact(read, t, layout, f, octave[f, sl], layer[f, sl],
                                         pos[f, sl], sigma_oct[f, sl], angle[f, sl], config))
    if parts:
        out = out.index_put((fr, slot), torch.cat(parts, 0))
    return out


def normalize_descriptors(hist: torch.Tensor, config: SiftConfig) -> torch.Tensor:
    """L2-normalise, clamp at ``desc_clamp``, renormalise (Lowe §6.1); RootSIFT optional.

    All-zero histograms stay zero. Gradient-safe at zero (double ``where``).
    """
    def l2(v):
        sq = torch.sum(v * v, dim=-1, keepdim=True)
        ok = sq > _EPS
        return torch.where(ok, v / torch.sqrt(torch.where(ok, sq, torch.ones_like(sq))),
                           torch.zeros_like(v))

    v = l2(hist)
    v = torch.clamp(v, max=config.desc_clamp)
    v = l2(v)
    if config.root_sift:
        s1 = torch.sum(torch.abs(v), dim=-1, keepdim=True)
        ok = s1 > _EPS
        v = torch.where(ok, v / torch.where(ok, s1, torch.ones_like(s1)), torch.zeros_like(v))
        pos = v > 0
        v = torch.where(pos, torch.sqrt(torch.where(pos, v, torch.ones_like(v))),
                        torch.zeros_like(v))
    return v
