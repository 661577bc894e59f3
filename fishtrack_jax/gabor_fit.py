"""Gradient fit of the Gabor stage's σx, σy, T and φ to fish masks (JAX only: autodiff).

The objective is the Fisher criterion J = (μ_fish − μ_background)² / (σ²_fish + σ²_background)
of the normalised Gabor response (thesis §2.3–2.4) over pre-processed frames, minimised as
−log J through the jit-compiled filter bank with optimistix's BFGS. σx, σy and T are searched
inside :data:`BOUNDS` through a logistic map; the orientation freely. A bank keeps its layout:
every filter's σ scale together, the periods scale by the fitted factor and the orientations
rotate together with φ. The application's entry point is ``fishtrack.tune_gabor`` (through
``fishtrack.backends.get("jax").fit_gabor``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from fishtrack.core.config.features import GaborConfig

from . import gabor

__all__ = ["BOUNDS", "fisher_loss", "fit_gabor"]

#: Search bounds (px) for σx, σy and the period T. Unbounded, the Fisher criterion on a
#: fish silhouette drifts towards huge blurs (σy ≫ the 31-px kernel) that fill the
#: silhouette but erase the stripes the projection search needs; the bounds keep the filter
#: a stripe detector that fits its kernel.
BOUNDS = {"sigma_x": (0.5, 4.0), "sigma_y": (1.0, 10.0), "period": (3.0, 24.0)}


def _to_unbounded(value: float, name: str) -> float:
    lo, hi = BOUNDS[name]
    if not lo < value < hi:
        raise ValueError(f"tune_gabor: starting {name}={value} lies outside the search bounds "
                         f"{BOUNDS[name]}")
    u = (value - lo) / (hi - lo)
    return math.log(u / (1.0 - u))


def _to_bounded(z, name: str):
    lo, hi = BOUNDS[name]
    return lo + (hi - lo) * jax.nn.sigmoid(z)


def fisher_loss(log_sx, log_sy, log_t, phi, enhanced, masks, gabor_cfg: GaborConfig):
    """−log J of the bank with σx = e^log_sx, σy = e^log_sy, T = e^log_t and orientation φ.

    Args:
        log_sx, log_sy, log_t, phi: traced scalars.
        enhanced: (B, H, W) float32 pre-processed frames; masks: (B, H, W) bool fish pixels.
        gabor_cfg: the starting bank (its static layout and the base the factors apply to).
    """
    base = gabor.params_from_config(gabor_cfg)
    params = gabor.GaborParams(
        sigma_x=jnp.exp(log_sx) * base.sigma_x / gabor_cfg.sigma_x,
        sigma_y=jnp.exp(log_sy) * base.sigma_y / gabor_cfg.sigma_y,
        period=jnp.exp(log_t) * base.period / gabor_cfg.period,
        orientation=base.orientation + (phi - gabor_cfg.orientation))
    resp = gabor.gabor_filter(enhanced, gabor_cfg, params)
    norm, _ = gabor.normalize_response(resp)
    m = masks.astype(norm.dtype)
    n_in = jnp.maximum(m.sum(), 1.0)
    n_out = jnp.maximum((1.0 - m).sum(), 1.0)
    mu_in = (norm * m).sum() / n_in
    mu_out = (norm * (1.0 - m)).sum() / n_out
    var_in = (((norm - mu_in) ** 2) * m).sum() / n_in
    var_out = (((norm - mu_out) ** 2) * (1.0 - m)).sum() / n_out
    fisher = (mu_in - mu_out) ** 2 / (var_in + var_out + 1e-8)
    return -jnp.log(fisher + 1e-12)


def _bounded_loss(z_sx, z_sy, z_t, phi, enhanced, masks, gabor_cfg):
    return fisher_loss(jnp.log(_to_bounded(z_sx, "sigma_x")), jnp.log(_to_bounded(z_sy, "sigma_y")),
                       jnp.log(_to_bounded(z_t, "period")), phi, enhanced, masks, gabor_cfg)


def fit_gabor(enhanced, masks, gabor_cfg: GaborConfig, *, max_steps: int, rtol: float,
              atol: float) -> dict[str, Any]:
    """Fit σx, σy, T and φ of ``gabor_cfg`` to ``masks`` on pre-processed frames.

    Returns:
        dict with ``gabor`` (the fitted ``GaborConfig``), ``initial_score`` and
        ``fitted_score`` (J), ``steps`` and ``result`` (optimistix's status as text).

    Raises:
        ValueError: a starting value outside :data:`BOUNDS` (named).
    """
    import optimistix as optx

    enhanced = jnp.asarray(enhanced, jnp.float32)
    m = jnp.asarray(masks)
    g = gabor_cfg

    def loss(theta, _args):
        return _bounded_loss(theta[0], theta[1], theta[2], theta[3], enhanced, m, g)

    theta0 = jnp.array([_to_unbounded(g.sigma_x, "sigma_x"), _to_unbounded(g.sigma_y, "sigma_y"),
                        _to_unbounded(g.period, "period"),
                        g.orientation], jnp.float32)
    solver = optx.BFGS(rtol=rtol, atol=atol)
    sol = optx.minimise(jax.jit(loss), solver, theta0, max_steps=max_steps, throw=False)
    th = np.asarray(sol.value, np.float64)
    if not np.all(np.isfinite(th)):
        th = np.asarray(theta0, np.float64)
    sx, sy, t = (float(_to_bounded(th[i], n)) for i, n in enumerate(("sigma_x", "sigma_y", "period")))
    t_scale = t / g.period
    fitted = dataclasses.replace(g, sigma_x=sx, sigma_y=sy, period=t,
                                 periods=tuple(float(t * t_scale) for t in g.periods),
                                 orientation=float(math.remainder(th[3], math.pi)))
    return {
        "gabor": fitted,
        "initial_score": float(np.exp(-float(loss(theta0, None)))),
        "fitted_score": float(np.exp(-float(loss(jnp.asarray(th, jnp.float32), None)))),
        "steps": int(sol.stats.get("num_steps", -1)),
        "result": str(sol.result),
    }
