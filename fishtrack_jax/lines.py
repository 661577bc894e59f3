"""Centre points and least-squares lines (thesis §2.5.2, eq. 2.20–2.21), vectorised with masks.

Tail: along each row i of the tail interval the leftmost h_l(i) and rightmost h_r(i) edge
pixels give the centre h_o(i) = (h_l + h_r) / 2 (eq. 2.20); rows lacking either side are
rejected. Body: the same along each column j of the body interval with the topmost and
bottommost edge pixels, v_o(j) = (v_l + v_r) / 2. Lines are fitted by weighted least squares
(eq. 2.21, weights 0/1 from the masks) as s = a + b·t: the tail, nearly vertical, as
x = a + b·y; the body, nearly horizontal, as y = a + b·x — regressing on the coordinate that
varies most keeps the fit well conditioned.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from fishtrack.core.types import Line  # one definition for both backends

__all__ = [
    "Line",
    "row_centres",
    "col_centres",
    "fit_line",
    "fit_line_refined",
    "intersect_tail_body",
]


def row_centres(
    edges: Bool[Array, "B H W"], row_mask: Bool[Array, "B H"], col_mask: Bool[Array, "B W"]
) -> tuple[Float[Array, "B H"], Bool[Array, "B H"]]:
    """Per-row centre h_o(i) = (h_l(i) + h_r(i)) / 2 of edge pixels inside the masks (eq. 2.20).

    Returns:
        (x centre (B, H) float32, valid (B, H) bool: row in the mask with a left and a right
        edge pixel that differ).
    """
    w = edges.shape[2]
    e = edges & col_mask[:, None, :]
    x = jnp.arange(w, dtype=jnp.int32)[None, None, :]
    left = jnp.min(jnp.where(e, x, w), axis=2)
    right = jnp.max(jnp.where(e, x, -1), axis=2)
    ok = row_mask & (left < w) & (right > left)
    centre = jnp.where(ok, 0.5 * (left + right).astype(jnp.float32), 0.0)
    return centre, ok


def col_centres(
    edges: Bool[Array, "B H W"], row_mask: Bool[Array, "B H"], col_mask: Bool[Array, "B W"]
) -> tuple[Float[Array, "B W"], Bool[Array, "B W"]]:
    """Per-column centre v_o(j) = (v_l(j) + v_r(j)) / 2 (top and bottom edge pixels, eq. 2.20)."""
    c, ok = row_centres(jnp.swapaxes(edges, 1, 2), col_mask, row_mask)
    return c, ok


def fit_line(
    t: Float[Array, "B N"], s: Float[Array, "B N"], weights: Float[Array, "B N"],
    min_points: int = 2, eps: float = 1e-6,
) -> Line:
    """Weighted least-squares line s = a + b·t per frame (eq. 2.21; normal equations).

    Solved in centred form (b = Σw(t − t̄)(s − s̄) / Σw(t − t̄)², a = s̄ − b t̄), which is the
    solution of eq. 2.21 without its cancellation. Invalid frames (fewer than ``min_points``
    weighted points, or all t equal) get a = b = 0.

    Args:
        t, s: (B, N) coordinates. weights: (B, N) ≥ 0 (0/1 masks for the thesis fit).
        min_points: n ≥ 2 (eq. 2.21 needs two points).

    Returns:
        ``Line``.
    """
    w = weights.astype(jnp.float32)
    n = jnp.sum(w, axis=1)
    safe_n = jnp.where(n > 0, n, 1.0)
    tm = jnp.sum(w * t, axis=1) / safe_n
    sm = jnp.sum(w * s, axis=1) / safe_n
    dt = t - tm[:, None]
    ds = s - sm[:, None]
    stt = jnp.sum(w * dt * dt, axis=1)
    sts = jnp.sum(w * dt * ds, axis=1)
    valid = (n >= min_points) & (stt > eps)
    b = jnp.where(valid, sts / jnp.where(valid, stt, 1.0), 0.0)
    a = jnp.where(valid, sm - b * tm, 0.0)
    return Line(a=a, b=b, n=n, valid=valid)


def fit_line_refined(
    t: Float[Array, "B N"], s: Float[Array, "B N"], weights: Float[Array, "B N"],
    min_points: int = 2, inlier_px: float = 3.0, refits: int = 2,
) -> tuple[Line, Float[Array, "B N"]]:
    """``fit_line``, then ``refits`` times again on the points within ``inlier_px`` of the line.

    Centre points from a stray edge (marine snow inside the region, a second stripe) pull a
    plain least-squares line; dropping points far from the previous fit is a fixed number of
    reweighting steps (static), not a data-dependent loop. If a refit has too few points the
    previous line is kept.

    Returns:
        (line, final 0/1 weights (B, N)).
    """
    line = fit_line(t, s, weights, min_points)
    w = weights
    for _ in range(int(refits)):
        res = jnp.abs(s - (line.a[:, None] + line.b[:, None] * t))
        w_new = weights * (res <= inlier_px).astype(weights.dtype)
        cand = fit_line(t, s, w_new, min_points)
        keep = cand.valid
        line = Line(
            a=jnp.where(keep, cand.a, line.a), b=jnp.where(keep, cand.b, line.b),
            n=jnp.where(keep, cand.n, line.n), valid=line.valid,
        )
        w = jnp.where(keep[:, None], w_new, w)
    return line, w


def intersect_tail_body(
    tail: Line, body: Line, eps: float = 1e-6
) -> tuple[Float[Array, "B 2"], Bool[Array, "B"]]:
    """Intersection of the tail line x = a_t + b_t·y with the body line y = a_b + b_b·x.

    x = (a_t + b_t a_b) / (1 − b_t b_b), y = a_b + b_b x.

    Returns:
        (point (B, 2) as (x, y), valid (B,): both lines valid and not parallel).
    """
    den = 1.0 - tail.b * body.b
    ok = tail.valid & body.valid & (jnp.abs(den) > eps)
    x = (tail.a + tail.b * body.a) / jnp.where(ok, den, 1.0)
    y = body.a + body.b * x
    pt = jnp.where(ok[:, None], jnp.stack([x, y], axis=1), 0.0)
    return pt, ok
