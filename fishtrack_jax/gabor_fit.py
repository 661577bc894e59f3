"""Gradient fit of the Gabor stage to a user's labels through a soft mirror of the feature path.

The hard path (``fishtrack_jax.features``) thresholds the normalised Gabor response and
searches projection curves with argmax and runs, which have no gradient. The surrogate here
keeps every step but makes it soft:

1. the bank of ``fishtrack_jax.gabor`` with traced σx, σy, T, φ and the carrier phase ψ
   (zero-mean variant as the config says; a bank keeps its layout: one σx, σy, ψ, the
   periods scaled together, the orientations rotated together);
2. min–max normalisation (§2.4), then S = sigmoid((n − threshold) / τ), the threshold at the
   temperature τ annealed towards the hard threshold (``TuneConfig.temperatures``);
3. soft projection curves: H_v(y) = Σ_x S, the soft tail-row selection
   r(y) = sigmoid((H_v − A) / τ_c) (eq. 2.13's "H_v > A"), H_h(x) = Σ_y S·r and the soft
   band columns c(x) = sigmoid((H_h − body_min_count) / τ_c);
4. the selected band mask M = S·r·c and the fish position, M's centroid.

Loss against the labels (label mask L, centre, long side ℓ, positive flag), on frames with
the fish: ``w_iou·(1 − IoU(R, L))`` with R = r·c the soft band box the projection search
selects; ``w_precision·(1 − Σ M·L / Σ M)``, the share of the thresholded band mass off the
fish (a matched filter minimises it; an overlap of M itself would reward a blur filling the
silhouette); ``w_pos·|p − centre|² / ℓ²``. On all frames, negatives included, a detection
Brier score ``w_det·(found − positive)²``, where "found" is the soft version of the hard
path's tail-row test (at least ``min_tail_rows`` rows, at most ``max_tail_fraction`` of the
frame).

Parameters are free reals θ = (z_σx, z_σy, z_T, φ, ψ) mapped into their bounds by a logistic
(σ in [sigma_min, ksize·sigma_max_fraction], T in [2 px (Nyquist), ksize·period_max_fraction]);
φ and ψ are free, wrapped into [0, π / n_orientations) and [−π, π) at the end. A cheap
screen scores the starts over orientation and period and the preset in one batched call at
the coldest temperature; the best ``refine_starts`` of them are refined together (``vmap``
over the starts of one optimistix BFGS solve) at each temperature in turn, the whole batch
of labelled frames in one jit-compiled loss. The torch twin is ``fishtrack_torch.gabor_fit``
(LBFGS on the same loss, the refined starts one after another).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fishtrack.core.config.features import FeatureConfig, GaborConfig
from fishtrack.core.config.tuning import TuneConfig
# The search space (bounds, θ of a config, the start grid) is array-library free: one home.
from fishtrack.core.gabor_search import (bounds, screen_candidates, starts,
                                         theta_from_gabor, wrap_phase)

from . import gabor

__all__ = ["bounds", "theta_from_gabor", "gabor_from_theta", "bank_params", "soft_path",
           "surrogate_loss", "loss_and_grad", "starts", "fit_gabor"]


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


def soft_path(theta, enhanced, feature_cfg: FeatureConfig, tune: TuneConfig, temperature):
    """The soft mirror of the feature path: (S, M, position (B, 2), found (B,), band box R).

    Args:
        theta: (5,) free parameters. enhanced: (B, H, W) pre-processed frames.
        feature_cfg: the path's static settings (bank layout, threshold, A, counts).
        temperature: the sigmoid threshold's temperature (traced scalar).
    """
    g, pc = feature_cfg.gabor, feature_cfg.projection
    params = bank_params(theta, g, tune)
    resp = gabor.gabor_filter(enhanced.astype(jnp.result_type(theta)), g, params)
    norm, _ = gabor.normalize_response(resp)
    s = gabor.soft_threshold(norm, pc.threshold, temperature)
    tc = tune.count_temperature
    hv = jnp.sum(s, axis=2)  # (B, H), eq. 2.13's row histogram
    r = jax.nn.sigmoid((hv - pc.tail_width_a) / tc)
    hh = jnp.sum(s * r[:, :, None], axis=1)  # (B, W), the column histogram in the rows
    c = jax.nn.sigmoid((hh - pc.body_min_count) / tc)
    m = s * r[:, :, None] * c[:, None, :]
    h, w = s.shape[1], s.shape[2]
    ys = jnp.arange(h, dtype=s.dtype)[None, :, None]
    xs = jnp.arange(w, dtype=s.dtype)[None, None, :]
    mass = jnp.sum(m, axis=(1, 2)) + tune.mass_eps
    pos = jnp.stack([jnp.sum(m * xs, axis=(1, 2)) / mass, jnp.sum(m * ys, axis=(1, 2)) / mass], 1)
    n_rows = jnp.sum(r, axis=1)
    tr = tune.rows_temperature
    found = (jax.nn.sigmoid((n_rows - pc.min_tail_rows) / tr)
             * jax.nn.sigmoid((pc.max_tail_fraction * h - n_rows) / tr))
    return s, m, pos, found, r[:, :, None] * c[:, None, :]


def surrogate_loss(theta, enhanced, label_mask, centre, scale, positive,
                   feature_cfg: FeatureConfig, tune: TuneConfig, temperature):
    """The scalar loss of θ against the labels (see the module docstring).

    Args:
        theta: (5,) float. enhanced: (B, H, W) float. label_mask: (B, H, W) float 0/1.
        centre: (B, 2) label centres (x, y). scale: (B,) label long sides (px, > 0).
        positive: (B,) float, 1 where the frame shows the fish, 0 on labelled negatives.
        feature_cfg, tune: static settings. temperature: traced scalar.
    """
    _, m, pos, found, region = soft_path(theta, enhanced, feature_cfg, tune, temperature)
    lm = label_mask.astype(m.dtype)
    # The band box the projection search finds (soft rows × soft columns) against the label.
    inter = jnp.sum(region * lm, axis=(1, 2))
    union = jnp.sum(region, axis=(1, 2)) + jnp.sum(lm, axis=(1, 2)) - inter + tune.mass_eps
    iou = inter / union
    # The share of the thresholded band mass on the fish: a matched filter maximises it
    # (a blur that fills the silhouette does not, unlike an overlap of the mask itself).
    precision = jnp.sum(m * lm, axis=(1, 2)) / (jnp.sum(m, axis=(1, 2)) + tune.mass_eps)
    err2 = jnp.sum((pos - centre) ** 2, axis=1) / jnp.maximum(scale, 1.0) ** 2
    pf = positive.astype(m.dtype)
    n_pos = jnp.maximum(jnp.sum(pf), 1.0)
    fit = jnp.sum(pf * (tune.weight_iou * (1.0 - iou) + tune.weight_precision * (1.0 - precision)
                        + tune.weight_position * err2)) / n_pos
    # Brier score, bounded: one hopeless frame cannot swamp the fit as a log-loss would.
    det = jnp.mean((found - pf) ** 2)
    return fit + tune.weight_detection * det


@functools.partial(jax.jit, static_argnames=("feature_cfg", "tune"))
def _loss_and_grad(theta, enhanced, label_mask, centre, scale, positive, temperature,
                   feature_cfg, tune):
    return jax.value_and_grad(surrogate_loss)(theta, enhanced, label_mask, centre, scale,
                                              positive, feature_cfg, tune, temperature)


def loss_and_grad(theta, enhanced, label_mask, centre, scale, positive,
                  feature_cfg: FeatureConfig, tune: TuneConfig, temperature):
    """(loss, dloss/dθ) in one compiled call (parity tests, the seam's ``surrogate_loss``)."""
    return _loss_and_grad(theta, enhanced, label_mask, centre, scale, positive, temperature,
                          feature_cfg, tune)


@functools.partial(jax.jit, static_argnames=("feature_cfg", "tune"))
def _start_losses(thetas, data, temperature, feature_cfg, tune):
    # lax.map, not vmap: the screen's (S, B, K, H, W) spectra would not fit in memory at once
    return jax.lax.map(lambda th: surrogate_loss(th, *data, feature_cfg, tune, temperature),
                       thetas)


@functools.partial(jax.jit, static_argnames=("feature_cfg", "tune"))
def _refine(thetas0, data, temperature, free_phase, feature_cfg, tune):
    """BFGS from each of the (R, 5) starts at one temperature, batched: one solve, vmapped
    (the while loop runs until the slowest start has converged). ``free_phase`` (traced
    0/1, so both stages share one compiled solve) 0 holds ψ: its gradient is zero, so BFGS
    never moves it."""
    import optimistix as optx

    def fn(th, args):
        psi = free_phase * th[4:] + (1.0 - free_phase) * jax.lax.stop_gradient(th[4:])
        return surrogate_loss(jnp.concatenate([th[:4], psi]), *args, feature_cfg, tune,
                              temperature)

    solver = optx.BFGS(rtol=tune.solver_rtol, atol=tune.solver_atol)

    def one(th0):
        sol = optx.minimise(fn, solver, th0, args=data, max_steps=int(tune.max_steps),
                            throw=False)
        return sol.value, fn(sol.value, data), sol.stats["num_steps"]

    return jax.vmap(one)(thetas0)


def fit_gabor(enhanced, label_mask, centre, scale, positive, feature_cfg: FeatureConfig,
              tune: TuneConfig | None = None) -> dict[str, Any]:
    """Fit σx, σy, T, φ and ψ of ``feature_cfg.gabor`` to labelled frames.

    Args:
        enhanced: (B, H, W) pre-processed frames. label_mask: (B, H, W) bool/float.
        centre: (B, 2), scale: (B,), positive: (B,) as in :func:`surrogate_loss`.
        feature_cfg: the preset to start from (its static layout is kept).
        tune: ``TuneConfig`` (defaults when None).

    Returns:
        dict with ``gabor`` (fitted ``GaborConfig``), ``initial_loss`` and ``fitted_loss``
        (at the last temperature), ``steps`` (BFGS steps, all stages of the chosen start),
        ``theta`` (5,) and ``starts`` (per refined start: its θ0, final loss).
    """
    tune = tune or TuneConfig()
    f32 = jnp.float32
    data = (jnp.asarray(enhanced, f32), jnp.asarray(label_mask, f32), jnp.asarray(centre, f32),
            jnp.asarray(scale, f32), jnp.asarray(positive, f32))
    temps = [jnp.asarray(t, f32) for t in tune.temperatures]
    th_preset = jnp.asarray(theta_from_gabor(feature_cfg.gabor, tune), f32)
    # The screen: every start and the preset (last) in one call at the coldest temperature.
    cand = jnp.asarray(screen_candidates(feature_cfg.gabor, tune), f32)
    first = np.asarray(_start_losses(cand, data, temps[-1], feature_cfg, tune), np.float64)
    initial = float(first[-1])
    first = np.where(np.isfinite(first), first, np.inf)
    order = np.argsort(first, kind="stable")[: int(tune.refine_starts)]
    th0 = cand[jnp.asarray(order)]
    th, steps = th0, np.zeros(len(order), np.int64)
    # σ, T and φ through the anneal with ψ held at the preset's; then, if fitted, ψ freed at
    # the coldest temperature from there (freed from the start, the extra flat direction
    # left BFGS at worse optima of the others: stripes test, loss 0.713 against 0.701).
    stages = [(t, 0.0) for t in temps] + ([(temps[-1], 1.0)] if tune.fit_phase else [])
    for t, free in stages:
        new, val, n = _refine(th, data, t, jnp.asarray(free, f32), feature_cfg, tune)
        ok = np.all(np.isfinite(np.asarray(new)), axis=1) & np.isfinite(np.asarray(val))
        th = jnp.where(jnp.asarray(ok)[:, None], new, th)  # a start that blew up keeps its θ
        steps += np.asarray(n, np.int64)
    final = np.asarray(_start_losses(th, data, temps[-1], feature_cfg, tune), np.float64)
    final = np.where(np.isfinite(final), final, np.inf)
    k = int(np.argmin(final))
    best = {"theta": np.asarray(th[k]), "loss": float(final[k]), "steps": int(steps[k])}
    if not (best["loss"] < initial):  # never hand back something worse than the preset
        best = {"theta": np.asarray(th_preset), "loss": initial, "steps": best["steps"]}
    return {
        "gabor": gabor_from_theta(best["theta"], feature_cfg.gabor, tune),
        "initial_loss": initial, "fitted_loss": float(best["loss"]), "steps": best["steps"],
        "theta": np.asarray(best["theta"], np.float64),
        "starts": [{"theta0": np.asarray(th0[j]).tolist(), "loss": float(final[j])}
                   for j in range(len(order))],
    }
