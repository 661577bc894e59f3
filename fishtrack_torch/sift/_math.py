"""Elementwise helpers shared by the SIFT stages (twin of ``fishtrack_jax.sift._math``)."""

from __future__ import annotations

import torch

__all__ = ["fast_atan2", "safe_sqrt"]

# atan on [0, 1] by a 7th-order odd polynomial (max error 0.012° over the circle); the same
# coefficients as the JAX twin so both backends bin gradient orientations identically.
_A1, _A3, _A5, _A7 = 1.0, -0.327622764, 0.15931422, -0.0464964749
_HALF_PI = 1.5707963267948966
_PI = 3.141592653589793


def fast_atan2(y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """atan2(y, x) in (−π, π] by octant reduction and a polynomial (error < 0.012°).

    Used instead of ``torch.atan2`` only to stay bit-compatible with the JAX twin (whose
    XLA CPU ``atan2`` is slow; OpenCV's SIFT also uses a polynomial ``fastAtan2``). Returns 0
    at (0, 0); gradient-safe there (double ``where`` before the division).
    """
    ax = torch.abs(x)
    ay = torch.abs(y)
    mn = torch.minimum(ax, ay)
    mx = torch.maximum(ax, ay)
    ok = mx > 0
    a = torch.where(ok, mn / torch.where(ok, mx, torch.ones_like(mx)), torch.zeros_like(mx))
    s = a * a
    r = (((_A7 * s + _A5) * s + _A3) * s + _A1) * a
    r = torch.where(ay > ax, _HALF_PI - r, r)
    r = torch.where(x < 0, _PI - r, r)
    return torch.where(y < 0, -r, r)


def safe_sqrt(sq: torch.Tensor) -> torch.Tensor:
    """sqrt of a non-negative tensor with a finite gradient (0) at 0.

    The double ``where`` (STYLE.md §9: sqrt's gradient is infinite at 0) is only built
    when autograd records; without it ``sqrt`` alone gives the same values (sqrt(0) = 0)
    in one pass instead of four.
    """
    if torch.is_grad_enabled() and sq.requires_grad:
        nz = sq > 0
        return torch.where(nz, torch.sqrt(torch.where(nz, sq, torch.ones_like(sq))),
                           torch.zeros_like(sq))
    return torch.sqrt(sq)
