"""Least-squares affine verification of a pose cluster (thesis §3.4, Lowe 2004 §7.4).

A Hough cluster is only a coarse hypothesis. It is verified by fitting the affine map
``[u v]ᵀ = A [x y]ᵀ + t`` from model to frame to the cluster's matches by (masked)
least squares, then removing outliers iteratively, adding back any match (from all
candidates) that agrees with the fit, and accepting the pose when at least 3 matches
agree within a residual bound. The loop has a fixed bound (``max_iter``) so the whole
verification is one jit-compiled, vmap-able function.

The normal equations of the 6 affine parameters separate into one 3 × 3 system with two
right-hand sides (the u and v rows share the design matrix [x y 1]). Coordinates are
centred and scaled first, so the system is well conditioned for any pixel range.

The twin is :func:`fishtrack_torch.affine.fit_affine`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from fishtrack.core.types import AffineFit  # one definition for both backends

__all__ = ["AffineFit", "apply_affine", "fit_affine", "fit_affine_lstsq"]

#: Minimum agreeing matches to accept a pose (thesis §3.4: "as few as 3 features").
MIN_INLIERS = 3
#: Bound on the outlier-removal iterations (Lowe 2004 §7.4 iterates until stable).
MAX_ITER = 8
#: Minimum determinant of the normalised 3 × 3 normal matrix (per point); smaller means
#: the points are (nearly) collinear and the affine is not determined.
MIN_NORMALISED_DET = 1e-4


def apply_affine(matrix: Float[Array, "*B 2 3"], xy: Float[Array, "*B N 2"]) -> Float[Array, "*B N 2"]:
    """Map points (N, 2) through a (2, 3) affine: ``xy @ A.T + t``."""
    return jnp.matmul(xy, jnp.swapaxes(matrix[..., :, :2], -1, -2)) + matrix[..., None, :, 2]


def fit_affine_lstsq(
    src: Float[Array, "M 2"], dst: Float[Array, "M 2"], mask: Bool[Array, " M"]
) -> tuple[Float[Array, "2 3"], Bool[Array, ""]]:
    """Masked least-squares affine from ``src`` to ``dst`` (Lowe 2004 eq. 4).

    Args:
        src: (M, 2) model points, pixels.
        dst: (M, 2) frame points, pixels.
        mask: (M,) bool, rows to use.

    Returns:
        ((2, 3) affine, well-posed flag: ≥ 3 rows, not collinear, finite).
    """
    w = mask.astype(jnp.float32)
    n = jnp.sum(w)
    safe_n = jnp.maximum(n, 1.0)
    # Normalise: centre on the masked mean, scale by the masked RMS spread.
    ms = jnp.sum(w[:, None] * src, axis=0) / safe_n
    md = jnp.sum(w[:, None] * dst, axis=0) / safe_n
    ss = jnp.sqrt(jnp.sum(w[:, None] * (src - ms[None, :]) ** 2) / safe_n + 1e-12)
    sd = jnp.sqrt(jnp.sum(w[:, None] * (dst - md[None, :]) ** 2) / safe_n + 1e-12)
    x = (src - ms[None, :]) / ss
    y = (dst - md[None, :]) / sd
    design = jnp.concatenate([x, jnp.ones_like(x[:, :1])], axis=1)  # (M, 3)
    normal = jnp.einsum("m,mi,mj->ij", w, design, design, precision=jax.lax.Precision.HIGHEST)
    rhs = jnp.einsum("m,mi,mj->ij", w, design, y, precision=jax.lax.Precision.HIGHEST)
    det = jnp.linalg.det(normal / safe_n)
    well = (n >= 3) & (det > MIN_NORMALISED_DET)
    # Regularise only when ill-posed, so the solve never produces NaN inside jit.
    normal = jnp.where(well, normal, normal + jnp.eye(3, dtype=normal.dtype))
    theta = jnp.linalg.solve(normal, rhs)  # (3, 2): rows x, y, 1; columns u, v
    a_n = theta[:2, :].T  # (2, 2) in normalised coordinates
    t_n = theta[2, :]
    # Undo the normalisation: dst = md + sd (a_n (src - ms) / ss + t_n).
    a = a_n * (sd / ss)
    t = md + sd * t_n - a @ ms
    matrix = jnp.concatenate([a, t[:, None]], axis=1)
    well = well & jnp.all(jnp.isfinite(matrix))
    return jnp.where(well, matrix, jnp.zeros_like(matrix)), well


@functools.partial(jax.jit, static_argnames=("max_iter", "min_inliers"))
def fit_affine(
    src: Float[Array, "M 2"],
    dst: Float[Array, "M 2"],
    seed: Bool[Array, " M"],
    candidates: Bool[Array, " M"] | None = None,
    residual_tol: float | Float[Array, ""] = 3.0,
    *,
    max_iter: int = MAX_ITER,
    min_inliers: int = MIN_INLIERS,
) -> AffineFit:
    """Fit, clean and verify an affine pose from matches (thesis §3.4).

    Starting from the ``seed`` matches (a Hough cluster), each iteration refits and drops
    the matches whose residual exceeds ``max(residual_tol, half the largest residual)``
    — the worst go first, so a cluster that is half outliers still converges. Then every
    ``candidate`` within ``residual_tol`` of the fit joins, the affine is refitted on
    those, and the inliers are the candidates within ``residual_tol`` of the final fit.

    Args:
        src: (M, 2) model keypoint positions of the matches, pixels.
        dst: (M, 2) frame keypoint positions of the matches, pixels.
        seed: (M,) bool, initial set (the Hough cluster's members).
        candidates: (M,) bool, matches allowed to join (default: ``seed``).
        residual_tol: residual bound in pixels (> 0); may be traced.
        max_iter: bound on the outlier-removal iterations, static.
        min_inliers: matches needed to accept, static (≥ 3).

    Returns:
        :class:`AffineFit`; ``ok`` False and a zero matrix when the pose is not verified.

    Raises:
        ValueError: if ``min_inliers < 3`` (an affine needs three points).

    Example:
        >>> src = jnp.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
        >>> fit = fit_affine(src, 2.0 * src + 5.0, jnp.ones(4, bool))
        >>> bool(fit.ok), int(fit.n_inliers), fit.matrix.round(3).tolist()
        (True, 4, [[2.0, 0.0, 5.0], [0.0, 2.0, 5.0]])
    """
    if min_inliers < 3:
        raise ValueError(f"min_inliers must be >= 3 for an affine, got {min_inliers}")
    src = jnp.asarray(src, jnp.float32)
    dst = jnp.asarray(dst, jnp.float32)
    finite = jnp.all(jnp.isfinite(src), axis=1) & jnp.all(jnp.isfinite(dst), axis=1)
    src = jnp.where(finite[:, None], src, 0.0)
    dst = jnp.where(finite[:, None], dst, 0.0)
    seed = seed & finite
    candidates = seed if candidates is None else (candidates & finite)
    tol = jnp.asarray(residual_tol, jnp.float32)

    def residuals(matrix):
        return jnp.linalg.norm(apply_affine(matrix, src) - dst, axis=-1)

    def step(_, mask):
        matrix, well = fit_affine_lstsq(src, dst, mask)
        r = residuals(matrix)
        worst = jnp.max(jnp.where(mask, r, 0.0))
        keep = mask & (r <= jnp.maximum(tol, 0.5 * worst))
        # An ill-posed fit keeps its mask (it will fail verification below).
        return jnp.where(well, keep, mask)

    mask = jax.lax.fori_loop(0, max_iter, step, seed)
    matrix, well = fit_affine_lstsq(src, dst, mask)
    grown = jnp.where(well, candidates & (residuals(matrix) <= tol), mask)
    matrix, well = fit_affine_lstsq(src, dst, grown)
    r = residuals(matrix)
    inliers = candidates & (r <= tol) & well
    n_in = jnp.sum(inliers).astype(jnp.int32)
    rms = jnp.sqrt(jnp.sum(jnp.where(inliers, r * r, 0.0)) / jnp.maximum(n_in, 1))
    ok = well & (n_in >= min_inliers)
    return AffineFit(
        matrix=jnp.where(ok, matrix, jnp.zeros_like(matrix)),
        inliers=inliers & ok,
        n_inliers=jnp.where(ok, n_in, 0),
        rms=rms,
        ok=ok,
    )
