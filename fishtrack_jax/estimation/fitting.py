"""Fitting the fusion variances by maximising the innovation likelihood (thesis §6.2).

For a recording's ``MeasurementStream`` the EKF's prediction-error decomposition gives the
log-likelihood of the measurements, Σ_k −½(y_kᵀS_k⁻¹y_k + log det S_k + m_k log 2π), a smooth
function of the noise variances (pixel σu², σv², the monocular-range variance scale, sonar σρ²,
σφ², and the process noise q). ``fit_variances`` minimises its negative over log-variances (so
every variance stays positive) with optimistix's BFGS, the gradient coming from JAX through the
whole ``lax.scan``. The sonar calibrates the monocular range where the two overlap: both
measure the same range, so the likelihood prefers the monocular variance scale under which the
video's ranges agree with the sonar's as often as they should.

With the Gauss–Markov bias states on (``FusionConfig.pixel_bias`` / ``mono_bias``), their
stationary variances and time constants are fitted the same way (log-parameterised).

Standard errors (the Cramér–Rao bound): at the optimum the observed Fisher information of the
free log-parameters θ is the Hessian of the total negative log-likelihood, I = ∂²(−ℓ)/∂θ²
(``jax.hessian`` through the scan); ``FitResult.log_std_errors`` are √diag(I⁻¹), the standard
errors of log σ², i.e. the relative standard errors of the variances (delta method), and
``std_errors`` those of the values themselves. The Hessian is evaluated in float64. A variance estimated from n independent
residuals has a relative standard error of about √(2/n): the ~15 sonar contacts of a 60 s
dive (one per 4 s sweep) give ≈ 37 %, so a 10 % recovery of the sonar variances needs a dive of
some 15–20 minutes (≈ 200+ contacts), whatever the optimiser.

While fitting, the gate is off (a hard gate is not differentiable): fit on a recording without
gross outliers, or clean it first. Every row's R is rebuilt from the parameters: the camera's
pixel variances and the sonar's variances are the same for every row; the monocular rows keep
their propagated variance (eq. 5.10–5.13) times the fitted scale.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from fishtrack.core.config import FusionConfig

from .ekf import ekf_filter, initial_state, robust_video_options
from .frames import SensorGeometry
from .measurements import MeasurementStream, apply_variances
from .params import FusionParams, params_from_config

__all__ = ["FitResult", "PARAM_NAMES", "apply_variances", "negative_log_likelihood",
           "fit_variances", "config_with_params", "objective_and_grad", "active_params"]

#: The fitted parameters, in ``FusionParams`` order.
PARAM_NAMES = FusionParams._fields


class FitResult(NamedTuple):
    """What ``fit_variances`` found.

    Attributes:
        params: fitted ``FusionParams`` (variances).
        config: the initial ``FusionConfig`` with the fitted values put in (sds = √variances).
        nll: mean negative log-likelihood per accepted row at the fit.
        nll_init: the same at the initial values.
        grad_norm: |∂nll/∂log-variances| at the fit (≈ 0 at a minimum).
        steps: BFGS iterations used.
        converged: optimistix reported success.
        rows: number of rows that entered the likelihood.
        fitted: names of the fitted parameters.
        log_std_errors: ``FusionParams`` of the standard errors of the log-parameters (the
            relative standard errors), from the Hessian at the fit; NaN for parameters not
            fitted or where the Hessian is not positive definite (not at a minimum).
        std_errors: ``FusionParams`` of the standard errors of the values (value × the above).
    """

    params: FusionParams
    config: object
    nll: float
    nll_init: float
    grad_norm: float
    steps: int
    converged: bool
    rows: int
    fitted: tuple = ()
    log_std_errors: FusionParams | None = None
    std_errors: FusionParams | None = None


def negative_log_likelihood(log_params, stream: MeasurementStream, geometry: SensorGeometry,
                            x0, P0, *, model: str = "cv_image", velocity_tau_s: float | None = FusionConfig.velocity_tau_s,
                            pixel_bias: bool = False, mono_bias: bool = False, video_outliers: bool = False,
                            heading_anchor: tuple[float, float] | None = None, video_outlier_clutter: bool = False):
    """Mean negative innovation log-likelihood per row, as a function of log-variances.

    Args:
        log_params: (k,) log of the first k ``FusionParams`` values (in ``PARAM_NAMES`` order;
            the rest take their defaults).
        stream, geometry, x0, P0: as for ``ekf_filter``.
        model, velocity_tau_s, pixel_bias, mono_bias, video_outliers, heading_anchor,
            video_outlier_clutter: the filter's static settings (``ekf_filter``).

    Returns:
        Scalar; differentiable with respect to ``log_params``.
    """
    params = FusionParams(*jnp.exp(log_params))
    out = ekf_filter(apply_variances(stream, params), geometry, params, x0, P0, use_gate=False,
                     model=model, velocity_tau_s=velocity_tau_s, pixel_bias=pixel_bias,
                     mono_bias=mono_bias, video_outliers=video_outliers, heading_anchor=heading_anchor,
                     video_outlier_clutter=video_outlier_clutter)
    n = jnp.maximum(jnp.sum(out.accepted), 1)
    return -jnp.sum(out.loglik) / n


def config_with_params(config, params: FusionParams):
    """A ``FusionConfig`` with the values of ``params`` (variances → sds)."""
    p = FusionParams(*[float(v) for v in params])
    return dataclasses.replace(
        config, pixel_sd_u_px=math.sqrt(p.pixel_var_u), pixel_sd_v_px=math.sqrt(p.pixel_var_v),
        mono_range_var_scale=p.mono_var_scale, sonar_range_sd_m=math.sqrt(p.sonar_range_var),
        sonar_bearing_sd_rad=math.sqrt(p.sonar_bearing_var), accel_psd_m2ps3=p.accel_psd,
        turn_rate_psd_rad2ps3=p.turn_rate_psd, pixel_bias_sd_u_px=math.sqrt(p.pixel_bias_var_u),
        pixel_bias_sd_v_px=math.sqrt(p.pixel_bias_var_v), pixel_bias_tau_s=p.pixel_bias_tau,
        mono_bias_sd=math.sqrt(p.mono_bias_var), mono_bias_tau_s=p.mono_bias_tau,
        video_outlier_prob=p.video_outlier_prob, video_outlier_sd_ratio=math.sqrt(p.video_outlier_var_ratio),
        video_outlier_persistence=p.video_outlier_persistence, accel_psd_forward_ratio=p.accel_forward_ratio)


def active_params(config) -> tuple[str, ...]:
    """The ``PARAM_NAMES`` a ``FusionConfig``'s filter uses (the turn rate's only with "ct",
    the bias parameters only with ``pixel_bias`` / ``mono_bias``)."""
    out = list(PARAM_NAMES[:6])
    if config.motion_model == "ct":
        out.append("turn_rate_psd")
    if config.pixel_bias:
        out += ["pixel_bias_var_u", "pixel_bias_var_v", "pixel_bias_tau"]
    if config.mono_bias:
        out += ["mono_bias_var", "mono_bias_tau"]
    return tuple(out)


def fit_variances(stream: MeasurementStream, geometry: SensorGeometry, init=None, *,
                  fit: tuple[str, ...] | None = None, max_steps: int = 100,
                  rtol: float = 1e-5, atol: float = 1e-5, std_errors: bool = True) -> FitResult:
    """Fit the fusion variances of a recording by BFGS on the innovation likelihood.

    Args:
        stream: the recording's ``MeasurementStream`` (video frames and sonar contacts).
        geometry: its ``SensorGeometry``.
        init: ``FusionConfig`` with the starting values (default ``FusionConfig()``); its motion
            model, τ and initial state are used as they are.
        fit: names (from ``PARAM_NAMES``) of the parameters to fit; the others stay at init.
            Leave out what the recording cannot inform (no sonar rows → no sonar variances).
            Default: all that the config's filter uses (``active_params``).
        max_steps: BFGS iteration limit.
        rtol, atol: optimistix BFGS tolerances (on the log-variances and the objective).
        std_errors: compute the standard errors (one Hessian: a second compilation).

    Returns:
        ``FitResult``.

    Raises:
        ValueError: on an unknown parameter name, one the config's filter does not use (its
            likelihood would be flat in it), or an empty stream.
    """
    from fishtrack.core.config import FusionConfig

    config = FusionConfig() if init is None else init
    active = active_params(config)
    fit = active if fit is None else tuple(fit)
    unknown = set(fit) - set(PARAM_NAMES)
    if unknown:
        raise ValueError(f"fit_variances: unknown parameters {sorted(unknown)}; choose from {PARAM_NAMES}")
    unused = [n for n in fit if n not in active]
    if unused:
        raise ValueError(f"fit_variances: {unused} are not used by this config's filter "
                         f"(motion_model={config.motion_model!r}, pixel_bias={config.pixel_bias}, "
                         f"mono_bias={config.mono_bias}); it uses {active}")
    if stream.times.shape[0] == 0:
        raise ValueError("fit_variances: the measurement stream is empty")
    dtype = geometry.focal_px.dtype
    base = params_from_config(config, dtype)
    free = tuple(name in fit for name in PARAM_NAMES)
    x0, P0 = initial_state(geometry, config)
    log_base = jnp.log(jnp.stack(list(base)))
    idx = jnp.asarray([i for i, f in enumerate(free) if f], jnp.int32)
    # Python values in args are static under optimistix's filter_jit; the objective is one
    # module-level function, so a second fit with the same shapes reuses the compilation.
    args = (stream, geometry, x0, P0, log_base, idx, config.motion_model, config.velocity_tau_s,
            (config.pixel_bias, config.mono_bias, *robust_video_options(config).values()))
    y0 = log_base[idx]
    nll_init, _ = objective_and_grad(y0, args)
    solver = optx.BFGS(rtol=rtol, atol=atol)
    sol = optx.minimise(_objective, solver, y0, args=args, max_steps=max_steps, throw=False)
    theta = sol.value
    nll, grad = objective_and_grad(theta, args)
    params = FusionParams(*jnp.exp(log_base.at[idx].set(theta)))
    n_rows = int(np.sum(np.asarray(stream.valid)))
    names = tuple(n for n in PARAM_NAMES if n in fit)
    log_se = se = None
    if std_errors:
        log_se_free = _log_std_errors(theta, args)
        full = np.full(len(PARAM_NAMES), np.nan)
        full[np.asarray(idx)] = log_se_free
        log_se = FusionParams(*[float(v) for v in full])
        se = FusionParams(*[float(v) * float(p) for v, p in zip(full, params)])
    return FitResult(params, config_with_params(config, params), float(nll), float(nll_init),
                     float(jnp.linalg.norm(grad)), int(sol.stats["num_steps"]),
                     bool(sol.result == optx.RESULTS.successful), n_rows, names, log_se, se)


def _log_std_errors(theta, args) -> np.ndarray:
    # In float64 whatever the fit's dtype: the information of strongly correlated parameters
    # (a bias's σ² and τ) is a small difference of large sums over the scan, and float32
    # rounding can make a positive-definite Hessian look indefinite.
    def f64(a):
        if isinstance(a, jax.Array) and jnp.issubdtype(a.dtype, jnp.floating):
            return a.astype(jnp.float64)
        return a

    with jax.enable_x64(True):
        h, _ = _hessian(f64(theta), jax.tree.map(f64, args))
        h = np.asarray(h, np.float64)
    h = 0.5 * (h + h.T)
    try:
        np.linalg.cholesky(h)
    except np.linalg.LinAlgError:
        return np.full(h.shape[0], np.nan)  # not at a minimum: no bound to report
    return np.sqrt(np.diag(np.linalg.inv(h)))


def _objective(theta_free, args):
    # args: (stream, geometry, x0, P0, log_base, idx, model, tau[, (pixel_bias, mono_bias)])
    stream, geometry, x0, P0, log_base, idx, model, tau, *rest = args
    pixel_bias, mono_bias, outliers, anchor, clutter = _static_flags(rest)
    return negative_log_likelihood(log_base.at[idx].set(theta_free), stream, geometry, x0, P0,
                                   model=model, velocity_tau_s=tau, pixel_bias=pixel_bias,
                                   mono_bias=mono_bias, video_outliers=outliers, heading_anchor=anchor,
                                   video_outlier_clutter=clutter)


def _static_flags(rest):
    # (pixel_bias, mono_bias, video_outliers, heading_anchor, video_outlier_clutter) from
    # args' optional last entry
    flags = tuple(rest[0]) if rest else ()
    return flags + (False, False, False, None, False)[len(flags):]


def _total_objective(theta_free, args):
    # (the sum of −log-likelihood over the accepted rows, their number), for the information
    stream, geometry, x0, P0, log_base, idx, model, tau, *rest = args
    pixel_bias, mono_bias, outliers, anchor, clutter = _static_flags(rest)
    params = FusionParams(*jnp.exp(log_base.at[idx].set(theta_free)))
    out = ekf_filter(apply_variances(stream, params), geometry, params, x0, P0, use_gate=False,
                     model=model, velocity_tau_s=tau, pixel_bias=pixel_bias, mono_bias=mono_bias,
                     video_outliers=outliers, heading_anchor=anchor, video_outlier_clutter=clutter)
    return -jnp.sum(out.loglik), jnp.sum(out.accepted)


#: (value, gradient) of the fitting objective with respect to the free log-variances, jitted
#: (``args`` as built by ``fit_variances``).
objective_and_grad = eqx.filter_jit(jax.value_and_grad(_objective))
#: The Hessian of the total negative log-likelihood (forward over reverse), for the standard
#: errors: (Hessian, accepted rows).
_hessian = eqx.filter_jit(jax.jacfwd(jax.jacrev(_total_objective, has_aux=True), has_aux=True))
