"""Gradient fit of the Gabor stage to a user's labels through a soft mirror of the feature path.

The hard path (``fishtrack_jax.features``) thresholds the normalised Gabor response and
searches projection curves with argmax and runs, which have no gradient. The surrogate here
keeps every step but makes it soft:

1. the bank of ``fishtrack_jax.gabor`` with traced σx, σy, T, φ and the carrier phase ψ
   (zero-mean variant as the config says; a bank keeps its layout: one σx, σy, ψ, the
   periods scaled together, the orientations rotated together);
2. min–max normalisation (§2.4), then S = sigmoid((n − threshold) / τ), the threshold at the
   temperature τ annealed towards the hard threshold (``TuneConfig.temperatures``);
3. the soft projection search, a twin of ``projection.segment`` step by step: the row
   histogram H_v, soft "H_v > A" (counts are soft-thresholded midway between the integers
   around the hard threshold, at ``count_temperature``), bridged by a max/min closing, and
   the run around the peak row (``soft_run_around``: the smallest membership on the way,
   ``and`` → ``min``); the column histogram H_h in those rows, the tail columns (the run
   around its spike above ``tail_column_fraction`` of it), the fish's columns (the bridged
   run of columns with ``body_min_count`` pixels), the body on the side with more mass
   (soft, ``side_temperature``), and the rows refined by the tail's column strip;
4. the soft lines and position, a twin of the hard path's (eq. 2.20–2.21, §5.2): per tail
   row the midpoint of its first and last pixel in the tail columns (``soft_extent``: the
   expected first and last "on" entry), per body column the same over the tail rows,
   weighted least-squares lines refitted ``line_refits`` times on soft inliers, their
   intersection, and the position moved along the body line towards its far end (the soft
   last inlier column) and across it, as ``features.extract_features`` does. On synthetic
   dives it lands within a few pixels of the hard path's position (tested).

Loss against the labels (label mask L, centre, long side ℓ, positive flag), on frames with
the fish: ``w_iou·(1 − IoU(R, L))`` with R the soft band box the projection search selects
(tail rows × the fish's columns); ``w_precision·(1 − Σ M·L / Σ M)`` with M = S·R, the share
of the thresholded band mass off the fish (a matched filter minimises it; an overlap of M
itself would reward a blur filling the silhouette); ``w_pos·e²/(1 + e²)``, e = |p − centre|
/ ℓ with p the position as the hard path computes it (before, the centroid of M, which is
not where the hard path puts the fish: the brown-water fit found the fish more often but
28 → 42 px off); and where the labels carry tail and body boxes, ``w_band·(1 − IoU)`` of
the soft tail band (tail rows × tail columns) and body band with them. On all frames,
negatives included, a detection Brier score ``w_det·(found − positive)²``, "found" the soft
"tail and body found" (tail rows at least ``min_tail_rows``, at most ``max_tail_fraction``
of the frame; at least ``min_body_cols`` body columns). The slope test of §2.4 (off by
default) and Canny (the soft path takes the thresholded pixels' extremes for the edges')
have no twin.

Before that detection surrogate a texture stage (``TuneConfig.texture_stage``,
:func:`texture_loss`) fits σx, σy, T and φ to the pattern inside the labels: the bank's
response energy over the label per unit kernel energy, against the label's power. The soft
projection search is a fish detector: on a stripe pattern it prefers a rotated filter that
gives it a cleaner tail/body structure, so by default ("hold") the detection stage then
refines only σx, σy and ψ, with φ and T the texture's.

Parameters are free reals θ = (z_σx, z_σy, z_T, φ, ψ) mapped into their bounds by a logistic
(σ in [sigma_min, ksize·sigma_max_fraction], T in [2 px (Nyquist), ksize·period_max_fraction]);
φ and ψ are free, wrapped into [0, π / n_orientations) and [−π, π) at the end. A cheap
screen scores the starts over orientation and period and the preset in one batched call at
the coldest temperature; the best ``refine_starts`` of them are refined together (``vmap``
over the starts of one optimistix BFGS solve) at each temperature in turn (ψ freed in the
last), the whole batch of labelled frames in one jit-compiled loss. The frames' FFTs are
taken once a fit (``image_spectra``); each evaluation transforms only the kernels and
inverts the products. The torch twin is ``fishtrack_torch.gabor_fit``
(LBFGS on the same loss, the refined starts one after another).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from fishtrack.core.config.features import FeatureConfig, GaborConfig
from fishtrack.core.config.tuning import TuneConfig
# The search space (bounds, θ of a config, the start grid) is array-library free: one home.
from fishtrack.core.gabor_search import (bounds, screen_candidates, starts,
                                         theta_from_gabor, wrap_phase)

from . import gabor

#: Added to the sums of soft masses that divide (an empty row or column).
_TINY = 1e-12
#: Floor of 1 − w before its logarithm in :func:`soft_extent` (float32 resolves 1 − 1e-7).
_OFF_FLOOR = 1e-7

__all__ = ["bounds", "theta_from_gabor", "gabor_from_theta", "bank_params", "SoftPath",
           "image_spectra", "bank_response", "soft_run_around", "count_above",
           "count_at_least", "soft_dilate", "soft_close", "soft_extent", "soft_search",
           "soft_lines", "soft_path", "surrogate_loss", "loss_and_grad", "starts", "fit_gabor",
           "label_power", "texture_loss", "texture_loss_and_grad"]


def _physical(theta, gabor_cfg: GaborConfig, tune: TuneConfig):
    b = bounds(gabor_cfg, tune)

    def squash(z, name):
        lo, hi = b[name]
        return lo + (hi - lo) * jax.nn.sigmoid(z)

    return (squash(theta[0], "sigma_x"), squash(theta[1], "sigma_y"),
            squash(theta[2], "period"), theta[3], theta[4])


def gabor_from_theta(theta, gabor_cfg: GaborConfig, tune: TuneConfig) -> GaborConfig:
    """The ``GaborConfig`` θ stands for: the bank layout of ``gabor_cfg``, φ and ψ wrapped."""
    th = np.asarray(theta, np.float64)
    b = bounds(gabor_cfg, tune)
    sx, sy, t = (lo + (hi - lo) / (1.0 + math.exp(-float(z)))
                 for z, (lo, hi) in zip(th[:3], (b["sigma_x"], b["sigma_y"], b["period"])))
    scale = t / gabor_cfg.period
    spacing = math.pi / int(gabor_cfg.n_orientations)
    return dataclasses.replace(gabor_cfg, sigma_x=sx, sigma_y=sy, period=t,
                               periods=tuple(float(p * scale) for p in gabor_cfg.periods),
                               orientation=float(th[3] % spacing),
                               carrier_phase=wrap_phase(float(th[4])))


def bank_params(theta, gabor_cfg: GaborConfig, tune: TuneConfig) -> gabor.GaborParams:
    """Traced (K,) bank parameters of θ (σ and ψ shared, periods scaled, orientations rotated)."""
    sx, sy, t, phi, psi = _physical(theta, gabor_cfg, tune)
    base = gabor.params_from_config(gabor_cfg)
    dt = jnp.result_type(theta)
    one = jnp.ones(base.period.shape, dt)
    return gabor.GaborParams(
        sigma_x=sx * one, sigma_y=sy * one,
        period=base.period.astype(dt) * (t / gabor_cfg.period),
        orientation=base.orientation.astype(dt) + (phi - gabor_cfg.orientation),
        phase=psi * one)


class SoftPath(NamedTuple):
    """The soft mirror's intermediate results (leading axis B).

    Attributes:
        soft: (B, H, W) the sigmoid-thresholded response S.
        rows: (B, H) soft tail rows (the run around the row-histogram peak, refined by the
            tail strip, as ``projection.segment``).
        tail_cols, body_cols, fish_cols: (B, W) soft tail columns, body columns (the side
            with more mass) and the fish's columns (their bridged run around the spike).
        position: (B, 2) the fish position (x, y) as the hard path computes it: the tail and
            body lines' intersection moved along and across the body line.
        tail_line, body_line: (B, 2) (a, b) of x = a + b·y and y = a + b·x.
        intersection: (B, 2). found: (B,) soft "tail and body found".
        side_right: (B,) soft "the body lies right of the tail".
    """

    soft: jax.Array
    rows: jax.Array
    tail_cols: jax.Array
    body_cols: jax.Array
    fish_cols: jax.Array
    position: jax.Array
    tail_line: jax.Array
    body_line: jax.Array
    intersection: jax.Array
    found: jax.Array
    side_right: jax.Array


def image_spectra(enhanced, gabor_cfg: GaborConfig):
    """The frames' real FFTs as ``gabor.gabor_filter`` takes them (polarity applied, mean
    removed, reflect-101 border, padded to ``gabor.fft_sizes``) and their means: constant
    during a fit, so taken once instead of at every loss evaluation."""
    x = 1.0 - enhanced if gabor_cfg.polarity < 0 else enhanced
    b, h, w = x.shape
    k = int(gabor_cfg.ksize)
    ny, nx = gabor.fft_sizes(h, w, k, k)
    mean = jnp.mean(x, axis=(1, 2))
    padded = gabor._fft_input(x - mean[:, None, None], k // 2, k // 2, ny, nx, "reflect")
    return jnp.fft.rfft2(padded), mean


def bank_response(spectra, mean, kernels, h: int, w: int):
    """(B, H, W) ``gabor.gabor_filter``'s response (the maximum over the bank) from
    :func:`image_spectra`: one inverse FFT a (frame, filter), as the hard path."""
    ny, nx = gabor.fft_sizes(h, w, kernels.shape[1], kernels.shape[2])
    fk = jnp.conj(jnp.fft.rfft2(kernels, s=(ny, nx)))
    full = jnp.fft.irfft2(spectra[:, None] * fk[None], s=(ny, nx))
    offset = mean[:, None] * jnp.sum(kernels, axis=(1, 2))[None, :]
    out = full[:, 0, :h, :w] + offset[:, 0, None, None]
    for j in range(1, kernels.shape[0]):
        out = jnp.maximum(out, full[:, j, :h, :w] + offset[:, j, None, None])
    return out


def _take(a, idx):
    return jnp.take_along_axis(a, idx[:, None], axis=1)[:, 0]


def soft_run_around(p, centre):
    """Soft twin of ``projection.run_around``: the membership of each index in the run around
    ``centre`` (B,) int is the smallest p from the centre to it (``and`` → ``min``; a product
    would decay along a long run of memberships just below 1). A masked minimum over (B, N,
    N): ``lax.cummin`` lowers to an associative scan whose gradient took minutes to compile."""
    n = p.shape[1]
    c = centre.astype(jnp.int32)[:, None, None]
    x = jnp.arange(n, dtype=jnp.int32)[None, :, None]  # the index asked about
    k = jnp.arange(n, dtype=jnp.int32)[None, None, :]  # the indices on the way
    between = (k >= jnp.minimum(c, x)) & (k <= jnp.maximum(c, x))
    return jnp.min(jnp.where(between, p[:, None, :], jnp.ones((), p.dtype)), axis=2)


def count_above(h, a: float, tau: float):
    """Soft "count h > a" for counts of (soft) pixels: 1/2 midway between the integers
    around the hard threshold (h > a ⇔ h ≥ ⌊a⌋ + 1), at temperature τ."""
    return jax.nn.sigmoid((h - (math.floor(a) + 0.5)) / tau)


def count_at_least(h, c: float, tau: float):
    """Soft "count h ≥ c" (h ≥ c ⇔ h > ⌈c⌉ − 1), midway as :func:`count_above`."""
    return count_above(h, math.ceil(c) - 1.0, tau)


def _shift(x, s: int, fill: float):
    if s == 0:
        return x
    pad = jnp.full((x.shape[0], abs(s)), fill, x.dtype)
    return (jnp.concatenate([pad, x[:, :-s]], axis=1) if s > 0
            else jnp.concatenate([x[:, -s:], pad], axis=1))


def soft_dilate(p, r: int):
    """Maximum over a window of 2r + 1 (zeros outside): the soft twin of widening a mask."""
    out = p
    for s in range(1, int(r) + 1):
        out = jnp.maximum(out, jnp.maximum(_shift(p, s, 0.0), _shift(p, -s, 0.0)))
    return out


def soft_close(p, gap: int):
    """Soft twin of ``projection.close_1d``: max/min in place of or/and."""
    if gap <= 0:
        return p
    dil = soft_dilate(p, gap)
    ero = dil
    for s in range(1, int(gap) + 1):
        ero = jnp.minimum(ero, jnp.minimum(_shift(dil, s, 1.0), _shift(dil, -s, 1.0)))
    return jnp.maximum(ero, p)


def soft_extent(weights, coords):
    """Soft (first, last) of ``coords`` (N,) along the last axis of ``weights`` (…, N) in
    [0, 1] (the hard path's outermost edge pixels, the body line's extreme inlier): the
    expected coordinate of the first entry that is on, p(x) = w(x)·Π_{x' < x}(1 − w(x')),
    and of the last. Far entries of tiny weight shift it by their weight, not exponentially
    as in a log-sum-exp."""
    coords = coords.reshape((1,) * (weights.ndim - 1) + coords.shape)
    l1 = jnp.log(jnp.clip(1.0 - weights, _OFF_FLOOR, 1.0))
    cs = jnp.cumsum(l1, axis=-1)
    p_first = weights * jnp.exp(cs - l1)  # Σ over x' < x
    p_last = weights * jnp.exp(cs[..., -1:] - cs)  # Σ over x' > x
    first = jnp.sum(p_first * coords, -1) / (jnp.sum(p_first, -1) + _TINY)
    last = jnp.sum(p_last * coords, -1) / (jnp.sum(p_last, -1) + _TINY)
    return first, last


def _weighted_line(t, s, w, eps: float):
    """Weighted least squares s = a + b·t per frame, centred form (``lines.fit_line``)."""
    n = jnp.sum(w, axis=1) + eps
    tm = jnp.sum(w * t, axis=1) / n
    sm = jnp.sum(w * s, axis=1) / n
    dt = t - tm[:, None]
    b = jnp.sum(w * dt * (s - sm[:, None]), axis=1) / (jnp.sum(w * dt * dt, axis=1) + eps)
    return sm - b * tm, b


def _robust_line(t, s, w0, fcfg: FeatureConfig, tune: TuneConfig):
    """``lines.fit_line_refined`` with soft inliers: refit ``line_refits`` times with the
    weights times sigmoid((inlier_px − |residual|) / inlier_temperature)."""
    a, b = _weighted_line(t, s, w0, tune.mass_eps)
    w = w0
    for _ in range(int(fcfg.line_refits)):
        res = jnp.abs(s - (a[:, None] + b[:, None] * t))
        w = w0 * jax.nn.sigmoid((fcfg.line_inlier_px - res) / tune.inlier_temperature)
        a, b = _weighted_line(t, s, w, tune.mass_eps)
    return a, b, w


def soft_search(s, feature_cfg: FeatureConfig, tune: TuneConfig):
    """Soft twin of ``projection.segment`` on the soft binary image S (B, H, W): (rows, tail
    columns, body columns, fish columns, side_right, tail found, body found)."""
    pc = feature_cfg.projection
    tc, tr = tune.count_temperature, tune.rows_temperature
    h, w = s.shape[1], s.shape[2]
    hv = jnp.sum(s, axis=2)  # eq. 2.13's row histogram
    peak = jax.lax.stop_gradient(jnp.argmax(hv, axis=1)).astype(jnp.int32)  # eq. 2.14
    above = count_above(hv, pc.tail_width_a, tc)
    rows0 = soft_run_around(soft_close(above, int(pc.tail_gap)), peak)
    hh = jnp.sum(s * rows0[:, :, None], axis=1)  # the column histogram in the tail rows
    xpk = jax.lax.stop_gradient(jnp.argmax(hh, axis=1)).astype(jnp.int32)
    hpk = jnp.max(hh, axis=1)
    tail_cols = soft_run_around(
        jax.nn.sigmoid((hh - pc.tail_column_fraction * hpk[:, None]) / tc), xpk)
    present = count_at_least(hh, pc.body_min_count, tc)
    fish = soft_run_around(jnp.maximum(soft_close(present, int(pc.body_gap)), tail_cols), xpk)
    cols = jnp.arange(w, dtype=jnp.int32)[None, :]
    left = (cols < xpk[:, None]).astype(s.dtype) * fish * (1.0 - tail_cols)
    right = (cols > xpk[:, None]).astype(s.dtype) * fish * (1.0 - tail_cols)
    side_right = jax.nn.sigmoid((jnp.sum(right * hh, 1) - jnp.sum(left * hh, 1))
                                / tune.side_temperature)
    body_cols = present * (side_right[:, None] * right + (1.0 - side_right[:, None]) * left)
    # The refinement: rows where the tail's column strip holds pixels, around the peak.
    strip = jnp.sum(s * tail_cols[:, None, :], axis=2)
    strip_on = soft_close(count_at_least(strip, 1.0, tc), int(pc.tail_gap))
    centre = jnp.where(jax.lax.stop_gradient(_take(strip_on, peak)) > 0.5, peak,
                       jax.lax.stop_gradient(jnp.argmax(strip, axis=1)).astype(jnp.int32))
    tail0 = _take(above, peak)
    rows = jnp.maximum(rows0, soft_run_around(strip_on, centre) * tail0[:, None])
    n_rows = jnp.sum(rows, axis=1)
    tail_found = (tail0 * count_at_least(n_rows, pc.min_tail_rows, tr)
                  * jax.nn.sigmoid((pc.max_tail_fraction * h - n_rows) / tr))
    body_found = tail_found * count_at_least(jnp.sum(body_cols, 1), pc.min_body_cols, tr)
    return rows, tail_cols, body_cols, fish, side_right, tail_found, body_found


def soft_lines(s, rows, tail_cols, body_cols, side_right, feature_cfg: FeatureConfig,
               tune: TuneConfig):
    """Soft twin of the hard path's centre points, lines and position (eq. 2.20–2.21, §5.2):
    (position (B, 2), tail (a, b), body (a, b), intersection (B, 2))."""
    fc, tc = feature_cfg, tune.count_temperature
    h, w = s.shape[1], s.shape[2]
    ys = jnp.arange(h, dtype=s.dtype)
    xs = jnp.arange(w, dtype=s.dtype)
    # eq. 2.20, tail: per row the midpoint of the outermost pixels in the tail columns
    # (widened by tail_margin_px, as the hard path's edge search).
    tmask = s * soft_dilate(tail_cols, int(fc.tail_margin_px))[:, None, :]
    x_lo, x_hi = soft_extent(tmask, xs)
    w_tail = rows * count_at_least(jnp.sum(tmask, axis=2), 2.0, tc)
    xc = jnp.where(w_tail > _TINY, 0.5 * (x_lo + x_hi), 0.0)
    # body: per column the midpoint of the outermost pixels in the tail rows.
    bmask = s * rows[:, :, None] * body_cols[:, None, :]
    y_lo, y_hi = soft_extent(jnp.swapaxes(bmask, 1, 2), ys)
    w_body = body_cols * count_at_least(jnp.sum(bmask, axis=1), 2.0, tc)
    yc = jnp.where(w_body > _TINY, 0.5 * (y_lo + y_hi), 0.0)
    yy = jnp.broadcast_to(ys[None, :], xc.shape)
    xx = jnp.broadcast_to(xs[None, :], yc.shape)
    ta, tb, _ = _robust_line(yy, xc, w_tail, fc, tune)
    ba, bb, wb = _robust_line(xx, yc, w_body, fc, tune)
    den = 1.0 - tb * bb
    den = jnp.where(jnp.abs(den) > 1e-3, den, jnp.where(den < 0, -1e-3, 1e-3))
    ix = (ta + tb * ba) / den
    inter = jnp.stack([ix, ba + bb * ix], axis=1)
    # The body line's far end: its extreme inlier column on the body's side.
    bx_lo, bx_hi = soft_extent(wb, xs)
    norm = jnp.sqrt(1.0 + bb * bb)
    across = jnp.stack([-bb, jnp.ones_like(bb)], axis=1) / norm[:, None]  # towards the belly

    def placed(far_x, sign):
        vec = jnp.stack([far_x, ba + bb * far_x], axis=1) - inter
        length = jnp.sqrt(jnp.sum(vec * vec, axis=1) + 1e-6)
        dvec = sign * jnp.stack([jnp.ones_like(bb), bb], axis=1) / norm[:, None]
        return (inter + (fc.body_offset_fraction * length)[:, None] * dvec
                + (fc.body_offset_across_fraction * length)[:, None] * across)

    sr = side_right[:, None]
    position = sr * placed(bx_hi, 1.0) + (1.0 - sr) * placed(bx_lo, -1.0)
    return position, jnp.stack([ta, tb], 1), jnp.stack([ba, bb], 1), inter


def _soft_from_spectra(theta, spectra, mean, h: int, w: int, feature_cfg: FeatureConfig,
                       tune: TuneConfig, temperature) -> SoftPath:
    g, pc = feature_cfg.gabor, feature_cfg.projection
    kernels = gabor.gabor_bank(bank_params(theta, g, tune), g.ksize, g.zero_mean)
    norm, _ = gabor.normalize_response(bank_response(spectra, mean, kernels, h, w))
    s = gabor.soft_threshold(norm, pc.threshold, temperature)
    rows, tcols, bcols, fish, side, tail_found, body_found = soft_search(s, feature_cfg, tune)
    pos, tl, bl, inter = soft_lines(s, rows, tcols, bcols, side, feature_cfg, tune)
    return SoftPath(s, rows, tcols, bcols, fish, pos, tl, bl, inter, body_found, side)


def soft_path(theta, enhanced, feature_cfg: FeatureConfig, tune: TuneConfig,
              temperature) -> SoftPath:
    """The soft mirror of the feature path (see the module docstring).

    Args:
        theta: (5,) free parameters. enhanced: (B, H, W) pre-processed frames.
        feature_cfg: the path's static settings (bank layout, threshold, A, counts, lines).
        temperature: the sigmoid threshold's temperature (traced scalar).
    """
    x = enhanced.astype(jnp.result_type(theta))
    spectra, mean = image_spectra(x, feature_cfg.gabor)
    return _soft_from_spectra(theta, spectra, mean, x.shape[1], x.shape[2], feature_cfg, tune,
                              temperature)


def _soft_iou(region, mask, eps):
    inter = jnp.sum(region * mask, axis=(1, 2))
    return inter / (jnp.sum(region, axis=(1, 2)) + jnp.sum(mask, axis=(1, 2)) - inter + eps)


def _loss(sp: SoftPath, label_mask, centre, scale, positive, bands, tune: TuneConfig):
    lm = label_mask.astype(sp.soft.dtype)
    eps = tune.mass_eps
    # The band box the projection search finds (soft tail rows × the fish's columns).
    region = sp.rows[:, :, None] * sp.fish_cols[:, None, :]
    iou = _soft_iou(region, lm, eps)
    # The share of the thresholded band mass on the fish: a matched filter maximises it
    # (a blur that fills the silhouette does not, unlike an overlap of the mask itself).
    m = sp.soft * region
    precision = jnp.sum(m * lm, axis=(1, 2)) / (jnp.sum(m, axis=(1, 2)) + eps)
    if tune.position_estimate == "centroid":  # the band mass's centroid (the old surrogate)
        h, w = m.shape[1], m.shape[2]
        mass = jnp.sum(m, axis=(1, 2)) + eps
        ys = jnp.arange(h, dtype=m.dtype)[None, :, None]
        xs = jnp.arange(w, dtype=m.dtype)[None, None, :]
        pos = jnp.stack([jnp.sum(m * xs, axis=(1, 2)) / mass,
                         jnp.sum(m * ys, axis=(1, 2)) / mass], axis=1)
    else:  # the hard path's estimate: the lines' intersection moved along the body line
        pos = sp.position
    e2 = jnp.sum((pos - centre) ** 2, axis=1) / jnp.maximum(scale, 1.0) ** 2
    err = e2 / (1.0 + e2)  # bounded: lines that miss by far cannot swamp the fit
    pf = positive.astype(m.dtype)
    per = (tune.weight_iou * (1.0 - iou) + tune.weight_precision * (1.0 - precision)
           + tune.weight_position * err)
    if bands is not None:  # the tail and body bands where the labels carry them
        bm = bands.astype(m.dtype)
        has = (jnp.sum(bm, axis=(2, 3)) > 0).astype(m.dtype)  # (B, 2)
        t_iou = _soft_iou(sp.rows[:, :, None] * sp.tail_cols[:, None, :], bm[:, 0], eps)
        b_iou = _soft_iou(sp.rows[:, :, None] * sp.body_cols[:, None, :], bm[:, 1], eps)
        per = per + tune.weight_band * (has[:, 0] * (1.0 - t_iou) + has[:, 1] * (1.0 - b_iou))
    fit = jnp.sum(pf * per) / jnp.maximum(jnp.sum(pf), 1.0)
    # Brier score, bounded: one hopeless frame cannot swamp the fit as a log-loss would.
    det = jnp.mean((sp.found - pf) ** 2)
    return fit + tune.weight_detection * det


def surrogate_loss(theta, enhanced, label_mask, centre, scale, positive,
                   feature_cfg: FeatureConfig, tune: TuneConfig, temperature, bands=None):
    """The scalar loss of θ against the labels (see the module docstring).

    Args:
        theta: (5,) float. enhanced: (B, H, W) float. label_mask: (B, H, W) float 0/1.
        centre: (B, 2) label centres (x, y). scale: (B,) label long sides (px, > 0).
        positive: (B,) float, 1 where the frame shows the fish, 0 on labelled negatives.
        feature_cfg, tune: static settings. temperature: traced scalar.
        bands: optional (B, 2, H, W) tail and body band masks (an empty one: not labelled).
    """
    sp = soft_path(theta, enhanced, feature_cfg, tune, temperature)
    return _loss(sp, label_mask, centre, scale, positive, bands, tune)


def _spectral_loss(theta, data, feature_cfg: FeatureConfig, tune: TuneConfig, temperature):
    spectra, mean, label_mask, centre, scale, positive, bands = data
    h, w = label_mask.shape[1], label_mask.shape[2]
    sp = _soft_from_spectra(theta, spectra, mean, h, w, feature_cfg, tune, temperature)
    return _loss(sp, label_mask, centre, scale, positive, bands, tune)


@functools.partial(jax.jit, static_argnames=("feature_cfg", "tune"))
def _loss_and_grad(theta, enhanced, label_mask, centre, scale, positive, temperature, bands,
                   feature_cfg, tune):
    return jax.value_and_grad(surrogate_loss)(theta, enhanced, label_mask, centre, scale,
                                              positive, feature_cfg, tune, temperature, bands)


def loss_and_grad(theta, enhanced, label_mask, centre, scale, positive,
                  feature_cfg: FeatureConfig, tune: TuneConfig, temperature, bands=None):
    """(loss, dloss/dθ) in one compiled call (parity tests, the seam's ``surrogate_loss``)."""
    return _loss_and_grad(theta, enhanced, label_mask, centre, scale, positive, temperature,
                          bands, feature_cfg, tune)


@functools.partial(jax.jit, static_argnames=("gabor_cfg", "tune"))
def _texture_loss_and_grad(theta, enhanced, label_mask, positive, gabor_cfg, tune):
    return jax.value_and_grad(texture_loss)(theta, enhanced, label_mask, positive, gabor_cfg,
                                            tune)


def texture_loss_and_grad(theta, enhanced, label_mask, positive, gabor_cfg: GaborConfig,
                          tune: TuneConfig):
    """(texture loss, its gradient) in one compiled call (parity tests)."""
    return _texture_loss_and_grad(theta, enhanced, label_mask, positive, gabor_cfg, tune)


@functools.partial(jax.jit, static_argnames=("gabor_cfg",))
def _spectra_jit(enhanced, gabor_cfg):
    return image_spectra(enhanced, gabor_cfg)


def label_power(enhanced, label_mask):
    """(B,) the mean over each label of the frame's squared deviation from its mean: what a
    unit-energy filter's response energy is measured against in :func:`texture_loss`."""
    x = enhanced - jnp.mean(enhanced, axis=(1, 2), keepdims=True)
    return jnp.sum(x * x * label_mask, axis=(1, 2)) / (jnp.sum(label_mask, axis=(1, 2)) + _TINY)


def _texture_from_spectra(theta, spectra, mean, inside, power, positive,
                          gabor_cfg: GaborConfig, tune: TuneConfig):
    h, w = inside.shape[1], inside.shape[2]
    kernels = gabor.gabor_bank(bank_params(theta, gabor_cfg, tune), gabor_cfg.ksize,
                               gabor_cfg.zero_mean)
    e = bank_response(spectra, mean, kernels, h, w) ** 2
    e_in = jnp.sum(e * inside, axis=(1, 2)) / (jnp.sum(inside, axis=(1, 2)) + tune.mass_eps)
    gain = e_in / (jnp.mean(jnp.sum(kernels * kernels, axis=(1, 2))) * power + _TINY)
    per = 1.0 / (1.0 + gain)
    return jnp.sum(positive * per) / jnp.maximum(jnp.sum(positive), 1.0)


def texture_loss(theta, enhanced, label_mask, positive, gabor_cfg: GaborConfig,
                 tune: TuneConfig):
    """The texture stage's loss (``TuneConfig.texture_stage``): on the frames with the fish,
    1 / (1 + g), g the mean over the label of the bank response's energy r² per unit kernel
    energy Σk², over the label's power (:func:`label_power`) — least for the filter matched
    to the pattern inside the label (a unit-energy band-pass on the stripes' period and
    orientation passes most of it). No threshold and no projection search, so it reads a
    stripe pattern that the fish detector's surrogate cannot. (A ratio against the energy
    in a ring around the label was tried first: the fish's silhouette edges in the ring
    pulled the orientation 9° off on the barred-fish test.)

    Args:
        theta: (5,). enhanced: (B, H, W) pre-processed frames. label_mask: (B, H, W) 0/1.
        positive: (B,) 1 where the frame shows the fish.
    """
    x = enhanced.astype(jnp.result_type(theta))
    spectra, mean = image_spectra(x, gabor_cfg)
    lm = label_mask.astype(x.dtype)
    return _texture_from_spectra(theta, spectra, mean, lm, label_power(x, lm),
                                 positive.astype(x.dtype), gabor_cfg, tune)


def _stage_loss(th, data, kind: str, feature_cfg: FeatureConfig, tune: TuneConfig,
                temperature):
    if kind == "texture":
        spectra, mean, label_mask, _, _, positive, _, power = data
        return _texture_from_spectra(th, spectra, mean, label_mask, power, positive,
                                     feature_cfg.gabor, tune)
    return _spectral_loss(th, data[:7], feature_cfg, tune, temperature)


@functools.partial(jax.jit, static_argnames=("kind", "feature_cfg", "tune"))
def _start_losses(thetas, data, temperature, kind, feature_cfg, tune):
    # lax.map, not vmap: the screen's (S, B, K, H, W) spectra would not fit in memory at once
    return jax.lax.map(lambda th: _stage_loss(th, data, kind, feature_cfg, tune, temperature),
                       thetas)


@functools.partial(jax.jit, static_argnames=("kind", "feature_cfg", "tune"))
def _refine(thetas0, data, temperature, free, kind, feature_cfg, tune):
    """BFGS from each of the (R, 5) starts at one temperature, batched: one solve, vmapped
    (the while loop runs until the slowest start has converged). ``free`` (5,) traced 0/1,
    so every stage of a kind shares one compiled solve: a 0 holds that coordinate (its
    gradient is zero, so BFGS never moves it). Returns (θ, loss at θ, steps)."""
    import optimistix as optx

    def fn(th, args):
        held = free * th + (1.0 - free) * jax.lax.stop_gradient(th)
        return _stage_loss(held, args, kind, feature_cfg, tune, temperature)

    solver = optx.BFGS(rtol=tune.solver_rtol, atol=tune.solver_atol)

    def one(th0):
        sol = optx.minimise(fn, solver, th0, args=data, max_steps=int(tune.max_steps),
                            throw=False)
        return sol.value, fn(sol.value, data), sol.stats["num_steps"]

    return jax.vmap(one)(thetas0)


def fit_gabor(enhanced, label_mask, centre, scale, positive, feature_cfg: FeatureConfig,
              tune: TuneConfig | None = None, bands=None) -> dict[str, Any]:
    """Fit σx, σy, T, φ and ψ of ``feature_cfg.gabor`` to labelled frames.

    Args:
        enhanced: (B, H, W) pre-processed frames. label_mask: (B, H, W) bool/float.
        centre: (B, 2), scale: (B,), positive: (B,) as in :func:`surrogate_loss`.
        feature_cfg: the preset to start from (its static layout is kept).
        tune: ``TuneConfig`` (defaults when None).
        bands: optional (B, 2, H, W) tail and body band masks (empty where not labelled).

    Returns:
        dict with ``gabor`` (fitted ``GaborConfig``), ``initial_loss`` and ``fitted_loss``
        (at the last temperature), ``steps`` (BFGS steps, all stages of the chosen start),
        ``theta`` (5,) and ``starts`` (per refined start: its θ0, final loss).
    """
    tune = tune or TuneConfig()
    f32 = jnp.float32
    spectra, mean = _spectra_jit(jnp.asarray(enhanced, f32), feature_cfg.gabor)
    data = (spectra, mean, jnp.asarray(label_mask, f32), jnp.asarray(centre, f32),
            jnp.asarray(scale, f32), jnp.asarray(positive, f32),
            None if bands is None else jnp.asarray(bands, f32))
    temps = [jnp.asarray(t, f32) for t in tune.temperatures]
    th_preset = jnp.asarray(theta_from_gabor(feature_cfg.gabor, tune), f32)
    # The screen: every start and the preset (last) in one call at the coldest temperature.
    cand = jnp.asarray(screen_candidates(feature_cfg.gabor, tune), f32)
    first = np.asarray(_start_losses(cand, data, temps[-1], "detection", feature_cfg, tune),
                       np.float64)
    initial = float(first[-1])
    first = np.where(np.isfinite(first), first, np.inf)
    order = np.argsort(first, kind="stable")[: int(tune.refine_starts)]
    th0 = cand[jnp.asarray(order)]
    final = first[order]
    psi_free = 1.0 if tune.fit_phase else 0.0
    texture = None
    if tune.texture_stage != "off":
        # Stage 1: σx, σy, T, φ matched to the pattern inside the labels (ψ held), from the
        # same starts; its best θ then starts the detection stage.
        tdata = data + (label_power(jnp.asarray(enhanced, f32), data[2]),)
        tfirst = np.asarray(_start_losses(cand, tdata, temps[-1], "texture", feature_cfg,
                                          tune), np.float64)
        tfirst = np.where(np.isfinite(tfirst), tfirst, np.inf)
        torder = np.argsort(tfirst, kind="stable")[: int(tune.refine_starts)]
        tth, tval, tn = _refine(cand[jnp.asarray(torder)], tdata, temps[-1],
                                jnp.asarray([1.0, 1.0, 1.0, 1.0, 0.0], f32), "texture",
                                feature_cfg, tune)
        tval = np.where(np.all(np.isfinite(np.asarray(tth)), axis=1), np.asarray(tval),
                        np.inf)
        j = int(np.argmin(tval))
        texture = {"theta": np.asarray(tth[j], np.float64), "loss": float(tval[j]),
                   "initial_loss": float(tfirst[-1]), "steps": int(np.asarray(tn)[j]),
                   "gabor": gabor_from_theta(np.asarray(tth[j]), feature_cfg.gabor, tune)}
        if tune.texture_stage == "hold":  # φ and T stay the texture's; σ and ψ for detection
            th0 = tth[j:j + 1]
            final = np.array([np.inf])
        else:  # "start": the texture's θ competes with the screened starts
            th0 = jnp.concatenate([tth[j:j + 1], th0])
            final = np.concatenate([[np.inf], final])
    held = [1.0, 1.0, 0.0, 0.0] if tune.texture_stage == "hold" else [1.0, 1.0, 1.0, 1.0]
    th, steps = th0, np.zeros(th0.shape[0], np.int64)
    # σ, T and φ through the anneal with ψ held at the preset's; ψ freed (if fitted) at the
    # coldest temperature (freed from the start, the extra flat direction left BFGS at
    # worse optima of the others: stripes test, loss 0.713 against 0.701).
    stages = [(t, held + [0.0]) for t in temps[:-1]] + [(temps[-1], held + [psi_free])]
    for t, free in stages:
        new, val, n = _refine(th, data, t, jnp.asarray(free, f32), "detection", feature_cfg,
                              tune)
        val = np.asarray(val, np.float64)
        ok = np.all(np.isfinite(np.asarray(new)), axis=1) & np.isfinite(val)
        th = jnp.where(jnp.asarray(ok)[:, None], new, th)  # a start that blew up keeps its θ
        steps += np.asarray(n, np.int64)
    # The loss at the coldest temperature comes with the last solve (no extra call, no second
    # compilation of the screen for another number of starts); a start whose last solve blew
    # up keeps its screened loss if that was its only stage, else it is out.
    final = np.where(ok, val, final if len(stages) == 1 else np.inf)
    k = int(np.argmin(final))
    best = {"theta": np.asarray(th[k]), "loss": float(final[k]), "steps": int(steps[k])}
    # Never hand back something worse than the preset by the surrogate, except that with
    # texture_stage="hold" φ and T are the pattern's by design (the command's held-out
    # judgement by the hard path still decides whether the fit is kept).
    if tune.texture_stage != "hold" and not (best["loss"] < initial):
        best = {"theta": np.asarray(th_preset), "loss": initial, "steps": best["steps"]}
    return {
        "gabor": gabor_from_theta(best["theta"], feature_cfg.gabor, tune),
        "initial_loss": initial, "fitted_loss": float(best["loss"]), "steps": best["steps"],
        "theta": np.asarray(best["theta"], np.float64),
        "starts": [{"theta0": np.asarray(th0[j]).tolist(), "loss": float(final[j])}
                   for j in range(th0.shape[0])],
        "texture": texture,
    }
