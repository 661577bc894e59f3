"""Centre points and least-squares lines (thesis §2.5.2, eq. 2.20–2.21) in PyTorch.

The twin of :mod:`fishtrack_jax.lines`: edges are (B, 1, H, W) bool, masks (B, H) / (B, W),
lines ``s = a + b·t`` per frame.
"""

from __future__ import annotations

import torch

from fishtrack.core.types import Line  # one definition for both backends

__all__ = ["Line", "row_centres", "col_centres", "fit_line", "fit_line_refined",
           "intersect_tail_body"]


def _row_centres(e: torch.Tensor, row_mask: torch.Tensor, col_mask: torch.Tensor):
    w = e.shape[2]
    e = e & col_mask[:, None, :]
    x = torch.arange(w, device=e.device)[None, None, :]
    left = torch.where(e, x, torch.full_like(x, w)).amin(dim=2)
    right = torch.where(e, x, torch.full_like(x, -1)).amax(dim=2)
    ok = row_mask & (left < w) & (right > left)
    centre = torch.where(ok, 0.5 * (left + right).float(), torch.zeros((), device=e.device))
    return centre, ok


def row_centres(edges: torch.Tensor, row_mask: torch.Tensor, col_mask: torch.Tensor):
    """Per-row centre (h_l + h_r) / 2 of edge pixels inside the masks (eq. 2.20): (B, H) ×2."""
    return _row_centres(edges[:, 0], row_mask, col_mask)


def col_centres(edges: torch.Tensor, row_mask: torch.Tensor, col_mask: torch.Tensor):
    """Per-column centre (v_l + v_r) / 2 (eq. 2.20): (B, W) ×2."""
    return _row_centres(edges[:, 0].transpose(1, 2), col_mask, row_mask)


def fit_line(t: torch.Tensor, s: torch.Tensor, weights: torch.Tensor,
             min_points: int = 2, eps: float = 1e-6) -> Line:
    """Weighted least squares s = a + b·t (eq. 2.21, centred form), as the JAX twin."""
    w = weights.float()
    n = w.sum(dim=1)
    safe_n = torch.where(n > 0, n, torch.ones_like(n))
    tm = (w * t).sum(dim=1) / safe_n
    sm = (w * s).sum(dim=1) / safe_n
    dt = t - tm[:, None]
    ds = s - sm[:, None]
    stt = (w * dt * dt).sum(dim=1)
    sts = (w * dt * ds).sum(dim=1)
    valid = (n >= min_points) & (stt > eps)
    zero = torch.zeros_like(n)
    b = torch.where(valid, sts / torch.where(valid, stt, torch.ones_like(stt)), zero)
    a = torch.where(valid, sm - b * tm, zero)
    return Line(a=a, b=b, n=n, valid=valid)


def fit_line_refined(t, s, weights, min_points: int = 2, inlier_px: float = 3.0, refits: int = 2):
    """``fit_line`` plus ``refits`` inlier refits (see the JAX twin): (line, weights)."""
    line = fit_line(t, s, weights, min_points)
    w = weights
    for _ in range(int(refits)):
        res = (s - (line.a[:, None] + line.b[:, None] * t)).abs()
        w_new = weights * (res <= inlier_px).to(weights.dtype)
        cand = fit_line(t, s, w_new, min_points)
        keep = cand.valid
        line = Line(a=torch.where(keep, cand.a, line.a), b=torch.where(keep, cand.b, line.b),
                    n=torch.where(keep, cand.n, line.n), valid=line.valid)
        w = torch.where(keep[:, None], w_new, w)
    return line, w


def intersect_tail_body(tail: Line, body: Line, eps: float = 1e-6):
    """Intersection of x = a_t + b_t·y with y = a_b + b_b·x: ((B, 2) point, (B,) valid)."""
    den = 1.0 - tail.b * body.b
    ok = tail.valid & body.valid & (den.abs() > eps)
    x = (tail.a + tail.b * body.a) / torch.where(ok, den, torch.ones_like(den))
    y = body.a + body.b * x
    pt = torch.where(ok[:, None], torch.stack([x, y], dim=1), torch.zeros(()))
    return pt, ok
