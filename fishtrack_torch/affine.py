"""Least-squares affine verification of a pose cluster (thesis §3.4, Lowe 2004 §7.4).

Torch twin of :mod:`fishtrack_jax.affine` (see there for the method): masked least
squares on normalised coordinates, bounded outlier removal (the worst first), growth by
agreeing candidates, acceptance with ≥ 3 inliers within the residual bound.
"""

from __future__ import annotations

import torch
from jaxtyping import Bool, Float
from torch import Tensor

from fishtrack.core.types import AffineFit  # one definition for both backends

__all__ = ["AffineFit", "apply_affine", "fit_affine", "fit_affine_lstsq"]

MIN_INLIERS = 3
MAX_ITER = 8
MIN_NORMALISED_DET = 1e-4


def apply_affine(matrix: Float[Tensor, "*B 2 3"], xy: Float[Tensor, "*B N 2"]) -> Float[Tensor, "*B N 2"]:
    """Map points (N, 2) through a (2, 3) affine: ``xy @ A.T + t``."""
    return torch.matmul(xy, matrix[..., :, :2].transpose(-1, -2)) + matrix[..., None, :, 2]


def fit_affine_lstsq(src: Tensor, dst: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """Masked least-squares affine from ``src`` to ``dst``: ((2, 3) affine, well-posed flag)."""
    w = mask.float()
    n = w.sum()
    safe_n = n.clamp_min(1.0)
    ms = (w[:, None] * src).sum(0) / safe_n
    md = (w[:, None] * dst).sum(0) / safe_n
    ss = torch.sqrt((w[:, None] * (src - ms) ** 2).sum() / safe_n + 1e-12)
    sd = torch.sqrt((w[:, None] * (dst - md) ** 2).sum() / safe_n + 1e-12)
    x = (src - ms) / ss
    y = (dst - md) / sd
    design = torch.cat([x, torch.ones_like(x[:, :1])], dim=1)
    normal = torch.einsum("m,mi,mj->ij", w, design, design)
    rhs = torch.einsum("m,mi,mj->ij", w, design, y)
    det = torch.linalg.det(normal / safe_n)
    well = (n >= 3) & (det > MIN_NORMALISED_DET)
    eye = torch.eye(3, dtype=normal.dtype, device=normal.device)
    normal = torch.where(well, normal, normal + eye)
    theta = torch.linalg.solve(normal, rhs)
    a = theta[:2, :].T * (sd / ss)
    t = md + sd * theta[2, :] - a @ ms
    matrix = torch.cat([a, t[:, None]], dim=1)
    well = well & torch.isfinite(matrix).all()
    return torch.where(well, matrix, torch.zeros_like(matrix)), well


def fit_affine(
    src: Float[Tensor, "M 2"],
    dst: Float[Tensor, "M 2"],
    seed: Bool[Tensor, " M"],
    candidates: Bool[Tensor, " M"] | None = None,
    residual_tol: float = 3.0,
    *,
    max_iter: int = MAX_ITER,
    min_inliers: int = MIN_INLIERS,
) -> AffineFit:
    """Fit, clean and verify an affine pose from matches (thesis §3.4).

    Same arguments and result as :func:`fishtrack_jax.affine.fit_affine`.
    """
    if min_inliers < 3:
        raise ValueError(f"min_inliers must be >= 3 for an affine, got {min_inliers}")
    src = torch.as_tensor(src).float()
    dst = torch.as_tensor(dst, device=src.device).float()
    seed = torch.as_tensor(seed, device=src.device).bool()
    finite = torch.isfinite(src).all(1) & torch.isfinite(dst).all(1)
    src = torch.where(finite[:, None], src, torch.zeros_like(src))
    dst = torch.where(finite[:, None], dst, torch.zeros_like(dst))
    seed = seed & finite
    candidates = seed if candidates is None else (torch.as_tensor(candidates, device=src.device).bool() & finite)
    tol = torch.as_tensor(residual_tol, dtype=torch.float32, device=src.device)

    def residuals(matrix):
        return torch.linalg.norm(apply_affine(matrix, src) - dst, dim=-1)

    mask = seed
    for _ in range(max_iter):  # bounded, as the JAX fori_loop
        matrix, well = fit_affine_lstsq(src, dst, mask)
        r = residuals(matrix)
        worst = torch.where(mask, r, torch.zeros_like(r)).max() if r.numel() else r.new_zeros(())
        keep = mask & (r <= torch.maximum(tol, 0.5 * worst))
        mask = torch.where(well, keep, mask)
    matrix, well = fit_affine_lstsq(src, dst, mask)
    grown = torch.where(well, candidates & (residuals(matrix) <= tol), mask)
    matrix, well = fit_affine_lstsq(src, dst, grown)
    r = residuals(matrix)
    inliers = candidates & (r <= tol) & well
    n_in = inliers.sum().to(torch.int32)
    rms = torch.sqrt(torch.where(inliers, r * r, torch.zeros_like(r)).sum() / n_in.clamp_min(1))
    ok = well & (n_in >= min_inliers)
    return AffineFit(
        matrix=torch.where(ok, matrix, torch.zeros_like(matrix)),
        inliers=inliers & ok,
        n_inliers=torch.where(ok, n_in, torch.zeros_like(n_in)),
        rms=rms,
        ok=ok,
    )
