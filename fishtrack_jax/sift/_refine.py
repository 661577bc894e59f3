"""Sub-sample refinement and rejection of extrema (thesis §3.2.2, eq. 3.7-3.13).

For every candidate slot, vectorised: fit the quadratic of eq. 3.7 in X = (x, y, σ) with
central differences on the 3×3×3 DoG cube, x̂ = −H⁻¹∇D (eq. 3.8). If any |x̂_i| > 0.5 the
sample moves to the neighbour (rounded offset, half to even as OpenCV's ``cvRound``) and
the fit is repeated, at most ``max_interp_steps`` times (a bounded ``lax.fori_loop``,
STYLE.md §6); points that leave layers 1 … S or the border, or that do not converge, are
rejected. Then the contrast test |D(x̂)| = |D + ½∇Dᵀx̂| ≥ ``contrast_threshold`` (eq. 3.9)
and the edge test on the 2×2 spatial Hessian, Det > 0 and Tr²/Det < (t + 1)²/t
(eq. 3.12-3.13; the Hessian holds second derivatives — eq. 3.10's products of first
derivatives are a slip of the text). Finally duplicates (several extrema converging to the
same sample) keep only their first slot, as OpenCV's ``removeDuplicatedSorted``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Bool, Float, Int

from fishtrack.core.config.sift import SiftConfig
from fishtrack.core.plans import cube_derivatives
from fishtrack.core.types import Refined  # one definition for both backends

from ._flat import FlatLayout, gather, octave_table

__all__ = ["Refined", "refine_extrema"]

# Offsets beyond this are numerically meaningless (OpenCV: INT_MAX / 3).
_MAX_OFFSET = 1e6


# the central differences are shared, backend-neutral math
_derivatives = cube_derivatives


def _solve3(g, h):
    """x̂ = −H⁻¹ g by the adjugate (H symmetric); non-finite where H is singular."""
    dx, dy, ds = g
    a, e, i, b, c, f = h  # dxx, dyy, dss, dxy, dxs, dys
    # H = [[a, b, c], [b, e, f], [c, f, i]]
    A = e * i - f * f
    B = c * f - b * i
    C = b * f - c * e
    E = a * i - c * c
    F = b * c - a * f
    I = a * e - b * b  # noqa: E741
    det = a * A + b * B + c * C
    bad = jnp.abs(det) < 1e-30
    det = jnp.where(bad, 1.0, det)
    x = -(A * dx + B * dy + C * ds) / det
    y = -(B * dx + E * dy + F * ds) / det
    s = -(C * dx + F * dy + I * ds) / det
    nan = jnp.float32(jnp.nan)
    return jnp.where(bad, nan, x), jnp.where(bad, nan, y), jnp.where(bad, nan, s)


def refine_extrema(dog_flat: Float[Array, "B T"], layout: FlatLayout,
                   octave: Int[Array, "B C"], layer: Int[Array, "B C"], row: Int[Array, "B C"],
                   col: Int[Array, "B C"], valid: Bool[Array, "B C"],
                   config: SiftConfig) -> Refined:
    """Taylor refinement (eq. 3.7-3.8) with moves, contrast and edge rejection (3.9-3.13).

    Args:
        dog_flat: ``(B, T)`` flat DoG buffer of all octaves (see ``_flat``).
        layout: its static layout.
        octave, layer, row, col, valid: ``(B, C)`` candidate samples (``find_extrema``).
        config: SIFT settings.

    Returns:
        :class:`Refined` over the same ``(B, C)`` slots.
    """
    ref = refine_slots(dog_flat, layout, octave, layer, row, col, valid, config)
    return remove_duplicates(ref, layout)


def refine_slots(dog_flat: Float[Array, "B T"], layout: FlatLayout,
                 octave: Int[Array, "B C"], layer: Int[Array, "B C"], row: Int[Array, "B C"],
                 col: Int[Array, "B C"], valid: Bool[Array, "B C"],
                 config: SiftConfig) -> Refined:
    """:func:`refine_extrema` slot by slot, without the duplicate removal (which compares
    slots with each other): independent per slot, so it can run on chunks of slots."""
    s_layers = config.n_scales_per_octave
    bd = config.border
    base, hh, ww = octave_table(layout, octave)
    d = np.arange(-1, 2)
    dl, dr, dc = [jnp.asarray(a.reshape(-1), jnp.int32) for a in np.meshgrid(d, d, d, indexing="ij")]
    cube = (dl[None, None] * (hh * ww)[..., None] + dr[None, None] * ww[..., None]
            + dc[None, None])  # (B, C, 27)

    def sample(l, r, c):
        centre = base + (l * hh + r) * ww + c
        return _derivatives(gather(dog_flat, centre[..., None] + cube))

    # status: 0 = still iterating, 1 = converged, 2 = rejected
    def step(_, state):
        l, r, c, off, status = state
        _, g, h = sample(l, r, c)
        xc, xr, xi = _solve3(g, h)
        active = status == 0
        finite = (jnp.isfinite(xc) & jnp.isfinite(xr) & jnp.isfinite(xi)
                  & (jnp.abs(xc) < _MAX_OFFSET) & (jnp.abs(xr) < _MAX_OFFSET)
                  & (jnp.abs(xi) < _MAX_OFFSET))
        small = (jnp.abs(xc) < 0.5) & (jnp.abs(xr) < 0.5) & (jnp.abs(xi) < 0.5)
        conv = active & finite & small
        move = active & finite & ~small
        xc0 = jnp.where(finite, xc, 0.0)
        xr0 = jnp.where(finite, xr, 0.0)
        xi0 = jnp.where(finite, xi, 0.0)
        nc = c + jnp.where(move, jnp.round(xc0), 0).astype(jnp.int32)
        nr = r + jnp.where(move, jnp.round(xr0), 0).astype(jnp.int32)
        nl = l + jnp.where(move, jnp.round(xi0), 0).astype(jnp.int32)
        outside = ((nl < 1) | (nl > s_layers) | (nc < bd) | (nc >= ww - bd)
                   | (nr < bd) | (nr >= hh - bd))
        reject = active & (~finite | (move & outside))
        new_status = jnp.where(conv, 1, jnp.where(reject, 2, status))
        keep = reject  # a rejected slot keeps its last in-range sample
        nc = jnp.where(keep, c, nc)
        nr = jnp.where(keep, r, nr)
        nl = jnp.where(keep, l, nl)
        new_off = jnp.where(conv[..., None], jnp.stack([xc0, xr0, xi0], -1), off)
        return nl, nr, nc, new_off, new_status

    status0 = jnp.where(valid, 0, 2).astype(jnp.int32)
    off0 = jnp.zeros(layer.shape + (3,), jnp.float32)
    l, r, c, off, status = lax.fori_loop(0, config.max_interp_steps, step,
                                         (layer, row, col, off0, status0))
    ok = status == 1
    v, g, h = sample(l, r, c)
    contrast = v + 0.5 * (g[0] * off[..., 0] + g[1] * off[..., 1] + g[2] * off[..., 2])
    dxx, dyy, _, dxy, _, _ = h
    tr = dxx + dyy
    det = dxx * dyy - dxy * dxy
    t = config.edge_ratio
    ok = ok & (jnp.abs(contrast) >= config.contrast_threshold)
    ok = ok & (det > 0) & (tr * tr * t < (t + 1) ** 2 * det)
    ok = ok & jnp.isfinite(contrast)
    return Refined(octave=octave, layer=l, row=r, col=c, offset=off,
                   contrast=jnp.where(ok, contrast, 0.0), valid=ok)


def remove_duplicates(ref: Refined, layout: FlatLayout) -> Refined:
    """The same final sample reached from several extrema keeps only its first slot (as
    OpenCV's ``removeDuplicatedSorted``)."""
    base, hh, ww = octave_table(layout, ref.octave)
    l, r, c, ok = ref.layer, ref.row, ref.col, ref.valid
    key = base + (l * hh + r) * ww + c
    key = jnp.where(ok, key, -1 - jnp.arange(key.shape[1], dtype=jnp.int32)[None])
    order = jnp.argsort(key, axis=1, stable=True)
    sk = jnp.take_along_axis(key, order, axis=1)
    dup_sorted = jnp.concatenate([jnp.zeros_like(sk[:, :1], bool), sk[:, 1:] == sk[:, :-1]], 1)
    dup = jnp.zeros_like(ok).at[jnp.arange(ok.shape[0])[:, None], order].set(dup_sorted)
    ok = ok & ~dup
    return ref._replace(contrast=jnp.where(ok, ref.contrast, 0.0), valid=ok)
