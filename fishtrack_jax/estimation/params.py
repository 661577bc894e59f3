"""The float parameters the estimators take as traced values (so they can be fitted).

``FusionParams`` is a NamedTuple of scalars (a pytree): changing a value never recompiles, and
``fitting.fit_variances`` differentiates the innovation likelihood with respect to them.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["FusionParams", "params_from_config", "chi2_quantile"]


class FusionParams(NamedTuple):
    """Noise parameters of the EKF (all > 0).

    The last ten have defaults so that the six-value form of earlier versions still builds;
    they are used only by the models that have the matching states (``motion.StateLayout``).

    Attributes:
        pixel_var_u: σu², px² (eq. 5.13).
        pixel_var_v: σv², px².
        mono_var_scale: multiplier on each frame's propagated monocular-range variance.
        sonar_range_var: σρ², m².
        sonar_bearing_var: σφ², rad².
        accel_psd: q, white-acceleration spectral density per axis, m²/s³.
        turn_rate_psd: q_ω, random-walk spectral density of the turn rate ("ct"), rad²/s³.
        pixel_bias_var_u, pixel_bias_var_v: stationary variances of the Gauss–Markov pixel
            biases b_u, b_v, px².
        pixel_bias_tau: their time constant τ_b, s.
        mono_bias_var: stationary variance of the monocular log-range bias b_m (dimensionless).
        mono_bias_tau: its time constant, s.
        video_outlier_prob: ε, the prior probability that a video row is off the fish (the
            two-component measurement model, ``FusionConfig.video_outlier_model``).
        video_outlier_var_ratio: the off-fish component's covariance over the on-fish one's
            (its sd ratio squared).
        video_outlier_persistence: ρ in [0, 1), the persistence of the off-fish state from one
            camera row to the next (0: independent rows; ``FusionConfig.video_outlier_persistence``).
        accel_forward_ratio: the forward axis's process noise over ``accel_psd`` ("cv_image":
            q on X′ is this × q; ``FusionConfig.accel_psd_forward_ratio``).
    """

    pixel_var_u: Float[Array, ""]
    pixel_var_v: Float[Array, ""]
    mono_var_scale: Float[Array, ""]
    sonar_range_var: Float[Array, ""]
    sonar_bearing_var: Float[Array, ""]
    accel_psd: Float[Array, ""]
    turn_rate_psd: Float[Array, ""] = 0.01
    pixel_bias_var_u: Float[Array, ""] = 9.0
    pixel_bias_var_v: Float[Array, ""] = 4.0
    pixel_bias_tau: Float[Array, ""] = 2.0
    mono_bias_var: Float[Array, ""] = 0.01
    mono_bias_tau: Float[Array, ""] = 3.0
    video_outlier_prob: Float[Array, ""] = 0.1
    video_outlier_var_ratio: Float[Array, ""] = 100.0
    video_outlier_persistence: Float[Array, ""] = 0.0
    accel_forward_ratio: Float[Array, ""] = 1.0


def params_from_config(config, dtype=jnp.float32) -> FusionParams:
    """``FusionParams`` from a ``fishtrack.core.config.FusionConfig`` (sds squared)."""
    a = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return FusionParams(a(config.pixel_sd_u_px ** 2), a(config.pixel_sd_v_px ** 2),
                        a(config.mono_range_var_scale), a(config.sonar_range_sd_m ** 2),
                        a(config.sonar_bearing_sd_rad ** 2), a(config.accel_psd_m2ps3),
                        a(config.turn_rate_psd_rad2ps3), a(config.pixel_bias_sd_u_px ** 2),
                        a(config.pixel_bias_sd_v_px ** 2), a(config.pixel_bias_tau_s),
                        a(config.mono_bias_sd ** 2), a(config.mono_bias_tau_s),
                        a(config.video_outlier_prob), a(config.video_outlier_sd_ratio ** 2),
                        a(config.video_outlier_persistence), a(config.accel_psd_forward_ratio))


def _chi2_cdf(x: float, dof: int) -> float:
    # Closed forms for the small dofs the measurements have (1, 2, 3).
    if dof == 1:
        return math.erf(math.sqrt(x / 2))
    if dof == 2:
        return 1.0 - math.exp(-x / 2)
    if dof == 3:
        return math.erf(math.sqrt(x / 2)) - math.sqrt(2 * x / math.pi) * math.exp(-x / 2)
    raise ValueError(f"chi-square dof must be 1, 2 or 3, got {dof}")


def chi2_quantile(prob: float, dof: int) -> float:
    """The chi-square quantile for dof 1–3 (bisection on the closed-form CDF)."""
    if not 0.0 < prob < 1.0:
        raise ValueError(f"chi2_quantile: prob must be in (0, 1), got {prob}")
    lo, hi = 0.0, 1.0
    while _chi2_cdf(hi, dof) < prob:
        hi *= 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _chi2_cdf(mid, dof) < prob:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
