"""Fitting the fusion variances by maximising the innovation likelihood (thesis §6.2).

For a recording's ``MeasurementStream`` the EKF's prediction-error decomposition gives the
log-likelihood of the measurements, Σ_k −½(y_kᵀS_k⁻¹y_k + log det S_k + m_k log 2π), a smooth
function of the noise variances (pixel σu², σv², the monocular-range variance scale, sonar σρ²,
σφ², and the process noise q). ``fit_variances`` minimises its negative over log-variances (so
every variance stays positive) with optimistix's BFGS, the gradient coming from JAX through the
whole ``lax.scan``. The sonar calibrates the monocular range where the two overlap: both
measure the same range, so the likelihood prefers the monocular variance scale under which the
video's ranges agree with the sonar's as often as they should.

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

from .ekf import ekf_filter, initial_state
from .frames import SensorGeometry
from .measurements import MeasurementStream
from .params import FusionParams, params_from_config
from .sensor_models import KIND_SONAR

__all__ = ["FitResult", "PARAM_NAMES", "apply_variances", "negative_log_likelihood",
           "fit_variances", "config_with_params", "objective_and_grad"]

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
    """

    params: FusionParams
    config: object
    nll: float
    nll_init: float
    grad_norm: float
    steps: int
    converged: bool
    rows: int


def apply_variances(stream: MeasurementStream, params: FusionParams) -> MeasurementStream:
    """The stream with every row's R rebuilt from ``params`` (monocular variance kept; the
    filter scales it by ``params.mono_var_scale``)."""
    dtype = stream.R.dtype
    sonar = stream.kind == KIND_SONAR
    d0 = jnp.where(sonar, params.sonar_range_var, params.pixel_var_u).astype(dtype)
    d1 = jnp.where(sonar, params.sonar_bearing_var, params.pixel_var_v).astype(dtype)
    d2 = jnp.where(sonar, 1.0, stream.R[:, 2, 2]).astype(dtype)
    r = jax.vmap(jnp.diag)(jnp.stack([d0, d1, d2], axis=-1))
    return stream._replace(R=r)


def negative_log_likelihood(log_params, stream: MeasurementStream, geometry: SensorGeometry,
                            x0, P0, *, model: str = "cv_image", velocity_tau_s: float | None = 4.0):
    """Mean negative innovation log-likelihood per row, as a function of log-variances.

    Args:
        log_params: (6,) log of the ``FusionParams`` values (in ``PARAM_NAMES`` order).
        stream, geometry, x0, P0: as for ``ekf_filter``.
        model, velocity_tau_s: motion model (static settings).

    Returns:
        Scalar; differentiable with respect to ``log_params``.
    """
    params = FusionParams(*jnp.exp(log_params))
    out = ekf_filter(apply_variances(stream, params), geometry, params, x0, P0, use_gate=False,
                     model=model, velocity_tau_s=velocity_tau_s)
    n = jnp.maximum(jnp.sum(out.accepted), 1)
    return -jnp.sum(out.loglik) / n


def config_with_params(config, params: FusionParams):
    """A ``FusionConfig`` with the values of ``params`` (variances → sds)."""
    p = [float(v) for v in params]
    return dataclasses.replace(config, pixel_sd_u_px=math.sqrt(p[0]), pixel_sd_v_px=math.sqrt(p[1]),
                               mono_range_var_scale=p[2], sonar_range_sd_m=math.sqrt(p[3]),
                               sonar_bearing_sd_rad=math.sqrt(p[4]), accel_psd_m2ps3=p[5])


def fit_variances(stream: MeasurementStream, geometry: SensorGeometry, init=None, *,
                  fit: tuple[str, ...] = PARAM_NAMES, max_steps: int = 100,
                  rtol: float = 1e-5, atol: float = 1e-5) -> FitResult:
    """Fit the fusion variances of a recording by BFGS on the innovation likelihood.

    Args:
        stream: the recording's ``MeasurementStream`` (video frames and sonar contacts).
        geometry: its ``SensorGeometry``.
        init: ``FusionConfig`` with the starting values (default ``FusionConfig()``); its motion
            model, τ and initial state are used as they are.
        fit: names (from ``PARAM_NAMES``) of the parameters to fit; the others stay at init.
            Leave out what the recording cannot inform (no sonar rows → no sonar variances).
        max_steps: BFGS iteration limit.
        rtol, atol: optimistix BFGS tolerances (on the log-variances and the objective).

    Returns:
        ``FitResult``.

    Raises:
        ValueError: on an unknown parameter name or an empty stream.
    """
    from fishtrack.config import FusionConfig

    config = FusionConfig() if init is None else init
    unknown = set(fit) - set(PARAM_NAMES)
    if unknown:
        raise ValueError(f"fit_variances: unknown parameters {sorted(unknown)}; choose from {PARAM_NAMES}")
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
    args = (stream, geometry, x0, P0, log_base, idx, config.motion_model, config.velocity_tau_s)
    y0 = log_base[idx]
    nll_init, _ = objective_and_grad(y0, args)
    solver = optx.BFGS(rtol=rtol, atol=atol)
    sol = optx.minimise(_objective, solver, y0, args=args, max_steps=max_steps, throw=False)
    theta = sol.value
    nll, grad = objective_and_grad(theta, args)
    params = FusionParams(*jnp.exp(log_base.at[idx].set(theta)))
    n_rows = int(np.sum(np.asarray(stream.valid)))
    return FitResult(params, config_with_params(config, params), float(nll), float(nll_init),
                     float(jnp.linalg.norm(grad)), int(sol.stats["num_steps"]),
                     bool(sol.result == optx.RESULTS.successful), n_rows)


def _objective(theta_free, args):
    stream, geometry, x0, P0, log_base, idx, model, tau = args
    return negative_log_likelihood(log_base.at[idx].set(theta_free), stream, geometry, x0, P0,
                                   model=model, velocity_tau_s=tau)


#: (value, gradient) of the fitting objective with respect to the free log-variances, jitted
#: (``args`` as built by ``fit_variances``).
objective_and_grad = eqx.filter_jit(jax.value_and_grad(_objective))
