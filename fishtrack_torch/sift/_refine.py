"""Sub-sample refinement and rejection of extrema in PyTorch (thesis §3.2.2, eq. 3.7-3.13).

Twin of :mod:`fishtrack_jax.sift._refine` (kornia has no counterpart: its
``ConvQuadInterp3d`` makes one soft, non-iterated step and ``SIFTFeature`` applies no contrast
or edge test). For every candidate slot, vectorised: fit the quadratic of eq. 3.7 with central
differences on the 3×3×3 DoG cube, x̂ = −H⁻¹∇D (eq. 3.8); if any |x̂_i| > 0.5 move to the
neighbour (rounded offset, half to even) and refit, at most ``max_interp_steps`` times (a
bounded loop over steps, not over points); reject points that leave layers 1 … S or the
border or do not converge. Then |D(x̂)| = |D + ½∇Dᵀx̂| ≥ ``contrast_threshold`` (eq. 3.9)
and Det > 0, Tr²/Det < (t + 1)²/t on the 2×2 spatial Hessian of second derivatives
(eq. 3.12-3.13). Duplicates (several extrema converging to one sample) keep their first slot.
"""

from __future__ import annotations

import numpy as np
import torch

from fishtrack.core.config.sift import SiftConfig
from fishtrack.core.plans import cube_derivatives
from fishtrack.core.types import Refined  # one definition for both backends

from ._flat import FlatLayout, octave_table

__all__ = ["Refined", "refine_extrema"]

# Offsets beyond this are numerically meaningless (OpenCV: INT_MAX / 3).
_MAX_OFFSET = 1e6


# the central differences are shared, backend-neutral math
_derivatives = cube_derivatives


def _solve3(g, h):
    """x̂ = −H⁻¹ g by the adjugate (H symmetric); NaN where H is singular."""
    dx, dy, ds = g
    a, e, i, b, c, f = h  # dxx, dyy, dss, dxy, dxs, dys
    A = e * i - f * f
    B = c * f - b * i
    C = b * f - c * e
    E = a * i - c * c
    F = b * c - a * f
    I = a * e - b * b  # noqa: E741
    det = a * A + b * B + c * C
    bad = torch.abs(det) < 1e-30
    det = torch.where(bad, torch.ones_like(det), det)
    x = -(A * dx + B * dy + C * ds) / det
    y = -(B * dx + E * dy + F * ds) / det
    s = -(C * dx + F * dy + I * ds) / det
    nan = torch.full_like(x, float("nan"))
    return torch.where(bad, nan, x), torch.where(bad, nan, y), torch.where(bad, nan, s)


def refine_extrema(dog_flat: torch.Tensor, layout: FlatLayout, octave: torch.Tensor,
                   layer: torch.Tensor, row: torch.Tensor, col: torch.Tensor,
                   valid: torch.Tensor, config: SiftConfig) -> Refined:
    """Taylor refinement (eq. 3.7-3.8) with moves, contrast and edge rejection (3.9-3.13).

    Args:
        dog_flat: ``(B, T)`` flat DoG buffer of all octaves (see ``_flat``).
        layout: its layout.
        octave, layer, row, col, valid: ``(B, C)`` candidate samples (``find_extrema``).
        config: SIFT settings.

    Returns:
        :class:`Refined` over the same ``(B, C)`` slots.
    """
    dev = dog_flat.device
    # Only the valid slots are refined (a compacted list over the batch; torch runs eagerly,
    # so padding slots cost nothing); results are scattered back to the (B, C) slots.
    fr, slot = valid.nonzero(as_tuple=True)
    n = fr.shape[0]
    octave_n = octave[fr, slot]
    l, r, c = layer[fr, slot], row[fr, slot], col[fr, slot]
    s_layers = config.n_scales_per_octave
    bd = config.border
    base, hh, ww = octave_table(layout, octave_n)
    d = np.arange(-1, 2)
    dl, dr, dc = [torch.as_tensor(a.reshape(-1), device=dev)
                  for a in np.meshgrid(d, d, d, indexing="ij")]
    cube = dl * (hh * ww)[:, None] + dr * ww[:, None] + dc  # (N, 27)

    # One 1-D ``take`` on the flattened batch (an index into (B, T) with a frame index per
    # row was 4× slower here); indices clipped to the frame's buffer as ``gather_rows``.
    t = dog_flat.shape[1]
    flat1d = dog_flat.reshape(-1)
    frame_off = (fr * t)[:, None]

    def sample(l, r, c):
        centre = base + (l * hh + r) * ww + c
        idx = (centre[:, None] + cube).clamp(0, t - 1) + frame_off
        return _derivatives(flat1d.take(idx))

    off = dog_flat.new_zeros((n, 3))
    # status: 0 = still iterating, 1 = converged, 2 = rejected
    status = torch.zeros(n, dtype=torch.int64, device=dev)
    for _ in range(config.max_interp_steps):  # bounded, as OpenCV's SIFT_MAX_INTERP_STEPS
        _, g, h = sample(l, r, c)
        xc, xr, xi = _solve3(g, h)
        active = status == 0
        finite = (torch.isfinite(xc) & torch.isfinite(xr) & torch.isfinite(xi)
                  & (torch.abs(xc) < _MAX_OFFSET) & (torch.abs(xr) < _MAX_OFFSET)
                  & (torch.abs(xi) < _MAX_OFFSET))
        small = (torch.abs(xc) < 0.5) & (torch.abs(xr) < 0.5) & (torch.abs(xi) < 0.5)
        conv = active & finite & small
        move = active & finite & ~small
        zero = torch.zeros_like(xc)
        xc0 = torch.where(finite, xc, zero)
        xr0 = torch.where(finite, xr, zero)
        xi0 = torch.where(finite, xi, zero)
        nc = c + torch.where(move, torch.round(xc0.detach()), zero.detach()).long()
        nr = r + torch.where(move, torch.round(xr0.detach()), zero.detach()).long()
        nl = l + torch.where(move, torch.round(xi0.detach()), zero.detach()).long()
        outside = ((nl < 1) | (nl > s_layers) | (nc < bd) | (nc >= ww - bd)
                   | (nr < bd) | (nr >= hh - bd))
        reject = active & (~finite | (move & outside))
        status = torch.where(conv, 1, torch.where(reject, 2, status))
        # a rejected slot keeps its last in-range sample
        c = torch.where(reject, c, nc)
        r = torch.where(reject, r, nr)
        l = torch.where(reject, l, nl)
        off = torch.where(conv[:, None], torch.stack([xc0, xr0, xi0], -1), off)
    ok = status == 1
    v, g, h = sample(l, r, c)
    contrast = v + 0.5 * (g[0] * off[:, 0] + g[1] * off[:, 1] + g[2] * off[:, 2])
    dxx, dyy, _, dxy, _, _ = h
    tr = dxx + dyy
    det = dxx * dyy - dxy * dxy
    t = config.edge_ratio
    ok = ok & (torch.abs(contrast) >= config.contrast_threshold)
    ok = ok & (det > 0) & (tr * tr * t < (t + 1) ** 2 * det)
    ok = ok & torch.isfinite(contrast)
    # Duplicates: the same final sample reached from several extrema keeps its first slot
    # (compacted entries keep the slot order within each frame).
    key = fr * dog_flat.shape[1] + base + (l * hh + r) * ww + c
    key = torch.where(ok, key, -1 - torch.arange(n, device=dev))
    order = torch.argsort(key, stable=True)
    sk = key[order]
    dup_sorted = torch.cat([torch.zeros_like(sk[:1], dtype=torch.bool), sk[1:] == sk[:-1]])
    dup = torch.zeros_like(ok).scatter(0, order, dup_sorted)
    ok = ok & ~dup

    def back(full, part):
        return full.index_put((fr, slot), part)

    return Refined(octave=octave, layer=back(layer, l), row=back(row, r), col=back(col, c),
                   offset=back(dog_flat.new_zeros(layer.shape + (3,)), off),
                   contrast=back(dog_flat.new_zeros(layer.shape),
                                 torch.where(ok, contrast, torch.zeros_like(contrast))),
                   valid=back(torch.zeros_like(valid), ok))
