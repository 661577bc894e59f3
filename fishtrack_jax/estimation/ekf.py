"""Extended Kalman filter and Rauch–Tung–Striebel smoother of the fish's position relative to
the vehicle (thesis §6.2's future work; asynchronous camera + sonar fusion).

State (``motion``): the fish's position and velocity relative to the vehicle — in the body
frame (``model="cv"``) or as image coordinates and forward distance in the camera frame
(``"cv_image"``, the default) — plus the log fish-size scale that the monocular range depends on;
constant velocity with white acceleration q, optionally decaying with τ (7 states), or a
nearly-constant turn (``"ct"``, an eighth state ω), optionally with Gauss–Markov bias states of
the video's pixel position and monocular range (``motion.StateLayout``). Each row
of a ``MeasurementStream`` is taken at its own time with its own covariance and measurement
function (``sensor_models``: camera projection or monocular range
via the camera mounting, sonar range/bearing via the sonar mounting): predict to the row's
time, then update. The whole recording is one ``jax.lax.scan``.

What happens to awkward rows (each sets a bit in ``FilterOutput.flags``):

* ``FLAG_INVALID``: the row's ``valid`` is False (no fish in that frame): predict only.
* ``FLAG_NAN``: a used value of z, R or the time is not finite: skipped (no predict if the time
  is NaN).
* ``FLAG_GATED``: the squared Mahalanobis distance yᵀS⁻¹y exceeds the chi-square quantile
  (dof = measurement size, ``gate_probability``): rejected, the prediction is kept.
* ``FLAG_REACQUIRED``: the row failed the gate, but it is the ``reacquire_after``-th gated row
  in a row from its sensor (sonar, camera): the filter, not the sensor, is taken to be lost;
  the predicted covariance is scaled up until the row just passes the gate, and the row is
  applied.
* ``FLAG_LOW_CONFIDENCE``: a camera row whose detection confidence (``MeasurementStream.confidence``)
  is below ``min_confidence``: rejected like a gated row (the video path itself doubts that it
  saw the fish). With ``confidence_weighting`` the camera rows above it get R / confidence.
* ``FLAG_CLOCK_BACKWARDS``: the row's time is earlier than the filter's clock. The filter does
  not predict backwards (Δt = 0); it updates with the row and takes its time as the new clock,
  so a clock that jumped back goes on from there. Out-of-order rows from two sensors are best
  handled by sorting the stream (``build_stream(sort=True)``, the default); this flag is for
  what is left after sorting (a recording fed unsorted, or a logger's clock jump).

The update is the Joseph form P = (I − KH)P(I − KH)ᵀ + KRKᵀ, as filterpy's, and the innovation
log-likelihood −½(yᵀS⁻¹y + log det S + m log 2π) of each accepted row is returned for fitting.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_solve
from jaxtyping import Array, Bool, Float, Int

from fishtrack.core.config import FusionConfig

from .frames import SensorGeometry, body_to_sensor
from .measurements import MeasurementStream, apply_variances
from .motion import (SCALE_INDEX, StateLayout, initial_state_for, process_noise, state_layout, state_to_body,
                     transition)
from .params import FusionParams, chi2_quantile, params_from_config
from .propagation import propagate
from .sensor_models import (_MIN_FORWARD_M, KIND_CAMERA_RANGE, KIND_DIMS, KIND_SONAR, M_MAX, dim_mask,
                            measure_body, wrap_angle)

__all__ = ["FilterOutput", "SmootherOutput", "FrameEstimate", "ekf_filter", "rts_smooth",
           "frame_estimates", "initial_state", "run_ekf", "FilterCarry", "initial_carry", "filter_options", "resolve_fusion_params", "heading_anchor_pixel", "robust_video_options", "FLAG_INVALID", "FLAG_NAN",
           "FLAG_GATED", "FLAG_CLOCK_BACKWARDS", "FLAG_REACQUIRED", "FLAG_LOW_CONFIDENCE", "SENSOR_CAMERA", "SENSOR_MONO", "SENSOR_SONAR"]

FLAG_INVALID = 1
FLAG_NAN = 2
FLAG_GATED = 4
FLAG_CLOCK_BACKWARDS = 8
FLAG_REACQUIRED = 16
FLAG_LOW_CONFIDENCE = 32

SENSOR_CAMERA = 1
SENSOR_MONO = 2
SENSOR_SONAR = 4


class FilterOutput(NamedTuple):
    """Per-row results of ``ekf_filter`` (N rows).

    Attributes:
        (n: the state length, 7 for "cv" / "cv_image", 8 for "ct", plus the bias states.)
        times: (N,) the filter clock after the row, s.
        dt: (N,) the prediction interval used before the row, s (≥ 0).
        F: (N, n, n) the transition used to predict to the row (for the smoother).
        x_pred, P_pred: (N, n), (N, n, n) predicted state and covariance at the row's time.
        x, P: (N, n), (N, n, n) state and covariance after the row (= prediction if skipped).
        innovation: (N, 3) z − h(x_pred), padded with zeros (bearing wrapped to (−π, π]).
        S: (N, 3, 3) innovation covariance (identity in padded slots).
        nis: (N,) squared Mahalanobis distance yᵀS⁻¹y (0 where not computed).
        dof: (N,) measurement size m of the row.
        kind: (N,) the row's kind (which sensor).
        accepted: (N,) bool, the update was applied.
        flags: (N,) int32 bit set of FLAG_*.
        loglik: (N,) innovation log-likelihood of the accepted rows (0 elsewhere).
    """

    times: Float[Array, " N"]
    dt: Float[Array, " N"]
    F: Float[Array, "N n n"]
    x_pred: Float[Array, "N n"]
    P_pred: Float[Array, "N n n"]
    x: Float[Array, "N n"]
    P: Float[Array, "N n n"]
    innovation: Float[Array, "N 3"]
    S: Float[Array, "N 3 3"]
    nis: Float[Array, " N"]
    dof: Int[Array, " N"]
    kind: Int[Array, " N"]
    accepted: Bool[Array, " N"]
    flags: Int[Array, " N"]
    loglik: Float[Array, " N"]


class FilterCarry(NamedTuple):
    """The filter's state between two rows (``lax.scan``'s carry): state x (n,), covariance
    P (n, n), clock t (relative s), consecutive gated rows per sensor n_gated (2,: sonar,
    camera), the last camera row's off-fish posterior pi_off (the video mixture's persistence;
    ε before any row). ``ekf_filter(..., carry=)`` starts from one and returns the one after its last row,
    so a long stream can be filtered in chunks (``chunked``)."""

    x: Float[Array, " n"]
    P: Float[Array, "n n"]
    t: Float[Array, ""]
    n_gated: Int[Array, " 2"]
    pi_off: Float[Array, ""]


class SmootherOutput(NamedTuple):
    """RTS-smoothed state per row: x (N, n), P (N, n, n)."""

    x: Float[Array, "N n"]
    P: Float[Array, "N n n"]


class FrameEstimate(NamedTuple):
    """The fused state per video frame (F frames).

    Position in the body frame; range, bearing and depth relative to the camera (camera frame,
    the same definitions as a synthetic dive's truth: range = |P_c|, bearing = atan2(Y_c, X_c),
    depth = Z_c), each with its standard deviation (first-order, eq. 5.13).

    Attributes:
        time: (F,) s.
        position_b: (F, 3) X_b, Y_b, Z_b, m.
        position_cov_b: (F, 3, 3).
        position_sd_b: (F, 3).
        velocity_b: (F, 3) m/s (NaN where the estimator has no velocity).
        velocity_sd_b: (F, 3).
        range_m, bearing_rad, depth_m: (F,).
        range_sd_m, bearing_sd_rad, depth_sd_m: (F,).
        sensors: (F,) int32 bits: SENSOR_CAMERA (the frame's pixel position was used),
            SENSOR_MONO (its monocular range was used), SENSOR_SONAR (a sonar range was used
            since the previous frame, or is held, for the hold-last rule).
        valid: (F,) bool, the estimate is usable (largest position sd below
            ``FusionConfig.max_valid_position_sd_m``, values finite).
        size_scale, size_scale_sd: (F,) κ, the fish's size relative to the size prior (§5.4)
            as the EKF has estimated it (1 ± the prior's spread until a sonar range and a
            monocular range overlap); NaN for the hold-last rule.
    """

    time: Float[Array, " F"]
    position_b: Float[Array, "F 3"]
    position_cov_b: Float[Array, "F 3 3"]
    position_sd_b: Float[Array, "F 3"]
    velocity_b: Float[Array, "F 3"]
    velocity_sd_b: Float[Array, "F 3"]
    range_m: Float[Array, " F"]
    bearing_rad: Float[Array, " F"]
    depth_m: Float[Array, " F"]
    range_sd_m: Float[Array, " F"]
    bearing_sd_rad: Float[Array, " F"]
    depth_sd_m: Float[Array, " F"]
    sensors: Int[Array, " F"]
    valid: Bool[Array, " F"]
    size_scale: Float[Array, " F"]
    size_scale_sd: Float[Array, " F"]


def initial_state(geometry: SensorGeometry, config, model: str | None = None) -> tuple[Array, Array]:
    """x0, P0 from a ``FusionConfig``: the fish ``initial_range_m`` ahead of the camera, at rest."""
    return initial_state_for(geometry, config, config.motion_model if model is None else model)


def _measure(x, kind, g: SensorGeometry, layout: StateLayout, anchor=None):
    # The padded prediction h(x) of a row of ``kind`` for a state of ``layout``; ``anchor``
    # (length m, speed floor m/s) predicts the camera's image anchor of a yawed fish.
    p_b, v_b = state_to_body(x, g, layout.model)
    hb = measure_body(p_b, kind, g)
    camera = kind != KIND_SONAR
    if anchor is not None:
        uv = heading_anchor_pixel(p_b, v_b, anchor[0] * jnp.exp(x[SCALE_INDEX]), anchor[1], g)
        hb = hb.at[:2].set(jnp.where(camera, uv, hb[:2]))
    # The monocular range sees X_c / κ (a fish larger than the prior looks nearer), times the
    # Gauss–Markov log-range bias e^(−b_m) when modelled.
    log_scale = x[SCALE_INDEX] + (x[layout.bias_m] if layout.bias_m >= 0 else 0.0)
    hb = hb.at[2].multiply(jnp.exp(-log_scale))
    if layout.bias_u >= 0:
        hb = hb.at[0].add(jnp.where(camera, x[layout.bias_u], 0.0)).at[1].add(
            jnp.where(camera, x[layout.bias_v], 0.0))
    return hb


def heading_anchor_pixel(p_b, v_b, length_m, speed_floor_mps, g: SensorGeometry):
    """(u, v) of a fish's image anchor: the mean of the projections of its two ends,
    p ± (L/2)·v̂, v̂ = v / √(|v|² + v₀²) the (softened) relative velocity direction.

    A fish yawed by δ from side-on at forward distance Z has its nearer end magnified, so the
    midpoint of its image moves from the projected centre by ≈ (L/4)·sin δ / Z of its image
    length towards that end (README, "Position bias (§5.2)"); at v = 0 this is the centre.
    """
    p_c = body_to_sensor(p_b, g.camera)
    v_c = g.camera.R.T @ v_b
    d = v_c / jnp.sqrt(jnp.sum(v_c ** 2) + speed_floor_mps ** 2)
    ends = p_c[None, :] + jnp.asarray([0.5, -0.5], p_c.dtype)[:, None] * length_m * d[None, :]
    x = jnp.maximum(ends[:, 0], _MIN_FORWARD_M)
    return jnp.stack([g.cx + g.focal_px * jnp.mean(ends[:, 1] / x), g.cy + g.focal_px * jnp.mean(ends[:, 2] / x)])


def _stationary_bias_prior(P0, layout: StateLayout, params: FusionParams):
    if layout.bias_u >= 0:
        P0 = P0.at[layout.bias_u, layout.bias_u].set(params.pixel_bias_var_u)
        P0 = P0.at[layout.bias_v, layout.bias_v].set(params.pixel_bias_var_v)
    if layout.bias_m >= 0:
        P0 = P0.at[layout.bias_m, layout.bias_m].set(params.mono_bias_var)
    return P0


def initial_carry(first_time, x0, P0, params: FusionParams, *, model: str = "cv", pixel_bias: bool = False,
                  mono_bias: bool = False) -> FilterCarry:
    """The carry ``ekf_filter`` starts a stream from: x0, P0 with the bias states' stationary
    variances, the clock at the stream's first time (0 if not finite), no gated rows."""
    layout = state_layout(model, pixel_bias, mono_bias)
    dtype = x0.dtype
    t = jnp.asarray(first_time)
    return FilterCarry(x0, _stationary_bias_prior(P0, layout, params),
                       jnp.where(jnp.isfinite(t), t, 0.0).astype(dtype), jnp.zeros(2, jnp.int32),
                       jnp.asarray(params.video_outlier_prob, dtype))


def _gate_table(gate_probability: float, dtype):
    return jnp.asarray([chi2_quantile(gate_probability, m) for m in (1, 2, 3)], dtype)


@functools.partial(jax.jit, static_argnames=("gate_probability", "use_gate", "measure_fn", "model",
                                               "velocity_tau_s", "reacquire_after", "pixel_bias",
                                               "mono_bias", "min_confidence",
                                               "confidence_weighting", "video_outliers", "heading_anchor",
                                               "video_outlier_clutter"))
def ekf_filter(stream: MeasurementStream, geometry: SensorGeometry, params: FusionParams,
               x0: Float[Array, " n"], P0: Float[Array, "n n"], *, gate_probability: float = FusionConfig.gate_probability,
               use_gate: bool = True, measure_fn: Callable | None = None,
               model: str = "cv", velocity_tau_s: float | None = None,
               reacquire_after: tuple[int, int] = (2, 30), pixel_bias: bool = False,
               mono_bias: bool = False,
               min_confidence: float = FusionConfig.min_video_confidence,
               confidence_weighting: bool = FusionConfig.video_confidence_weighting,
               video_outliers: bool = FusionConfig.video_outlier_model,
               heading_anchor: tuple[float, float] | None = None,
               video_outlier_clutter: bool = FusionConfig.video_outlier_clutter,
               carry: FilterCarry | None = None) -> FilterOutput | tuple[FilterOutput, FilterCarry]:
    """Filter a measurement stream forward in time (one ``lax.scan``).

    Args:
        stream: ``MeasurementStream`` (N rows), normally time-sorted.
        geometry: ``SensorGeometry`` (intrinsics and mountings).
        params: ``FusionParams``; q drives the prediction, ``mono_var_scale`` multiplies
            R[:, 2, 2] of monocular rows. R of the other rows is taken from the stream.
        x0, P0: prior state and covariance at the time of the first row, shaped
            (n,), (n, n) with n = ``motion.state_layout(model, pixel_bias, mono_bias).dim``
            (``initial_state`` builds them). The bias states' prior variances are replaced by
            their stationary variances from ``params`` (so that fitting those stays consistent).
        gate_probability: chi-square gate mass (static).
        use_gate: gate or not (static; fitting needs False: the gate is not differentiable).
        measure_fn: optional measurement function ``(x, kind, geometry) -> (3,)`` replacing
            the sensor models (static; tests use a linear one).
        model: motion model / state coordinates, "cv", "cv_image" or "ct" (``motion``; static).
        velocity_tau_s: velocity time constant τ, s, or None for constant velocity (static).
        reacquire_after: (sonar, camera) number of consecutive gated rows of that sensor after
            which the row is applied anyway (``FLAG_REACQUIRED``); 0 never (static).
        pixel_bias: add Gauss–Markov pixel-bias states b_u, b_v to camera rows (static).
        mono_bias: add a Gauss–Markov log-range bias b_m to monocular ranges (static).
        min_confidence: camera rows whose ``stream.confidence`` is below this are rejected
            (``FLAG_LOW_CONFIDENCE``) (static). Ignored when the stream has no confidence.
        confidence_weighting: give the other camera rows R / confidence (static).
        video_outliers: the two-component (on-fish / off-fish) video measurement model
            (``FusionConfig.video_outlier_model``; ε and the covariance ratio from ``params``):
            the update is the moment-matched mixture of the two components' Kalman updates,
            each weighted by its posterior probability given the innovation, the row's
            log-likelihood the mixture's, and the gate tests the off-fish component (static).
            With ``params.video_outlier_persistence`` ρ > 0 the off-fish state of successive
            camera rows is a Markov chain (stationary ε, persistence ρ): a row's prior is
            ε(1 − ρ) + ρ π with π the last camera row's posterior (1 after a gated row), so a
            path that has left the fish for another stays marked off for its stretch.
        heading_anchor: (fish length m, speed floor m/s) to predict the camera's image anchor
            of a yawed fish (``heading_anchor_pixel``), None for the body centre (static).
        video_outlier_clutter: with ``video_outliers``, the off-fish component carries no
            information on the fish (``FusionConfig.video_outlier_clutter``): its likelihood is
            the wide Gaussian's, but its update keeps the prediction (static).
        carry: None, or a ``FilterCarry`` to start from instead of x0, P0 and the first row's
            time (the one a previous chunk of the stream returned; ``initial_carry`` for the
            first); x0 and P0 then only give the shapes.

    Returns:
        ``FilterOutput`` (N rows); with ``carry``, (``FilterOutput``, the ``FilterCarry``
        after the last row).

    Raises:
        ValueError: (while tracing) an empty stream, an unknown model, or x0 / P0 not shaped
            (n,) / (n, n).
    """
    if stream.times.shape[0] == 0:
        raise ValueError("ekf_filter: the measurement stream is empty")
    layout = state_layout(model, pixel_bias, mono_bias)
    n_x = layout.dim
    if x0.shape != (n_x,) or P0.shape != (n_x, n_x):
        raise ValueError(f"ekf_filter: x0 must be ({n_x},) and P0 ({n_x}, {n_x}) for model {model!r} "
                         f"(pixel_bias={pixel_bias}, mono_bias={mono_bias}), got {x0.shape} and {P0.shape}")
    if stream.z.shape[1:] != (M_MAX,) or stream.R.shape[1:] != (M_MAX, M_MAX):
        raise ValueError(f"ekf_filter: stream z must be (N, {M_MAX}) and R (N, {M_MAX}, {M_MAX}), "
                         f"got {stream.z.shape} and {stream.R.shape}")
    if measure_fn is None:
        def h_fn(x, kind, g):
            return _measure(x, kind, g, layout, heading_anchor)
    else:
        h_fn = measure_fn
    dtype = x0.dtype
    init = initial_carry(stream.times[0], x0, P0, params, model=model, pixel_bias=pixel_bias,
                         mono_bias=mono_bias) if carry is None else FilterCarry(*carry)
    gate = _gate_table(gate_probability, dtype)
    eye_m = jnp.eye(M_MAX, dtype=dtype)
    eye_n = jnp.eye(n_x, dtype=dtype)

    re_sonar, re_camera = reacquire_after

    def step(carry, row):
        x, P, t_clock, n_gated, pi_off = carry
        t, kind, z, R, valid, conf = row
        t_ok = jnp.isfinite(t)
        back = t_ok & (t < t_clock)
        dt = jnp.where(t_ok & ~back, t - t_clock, 0.0).astype(dtype)
        x_pred, F = transition(x, dt, layout, params, velocity_tau_s)
        Q = process_noise(dt, params.accel_psd, x, layout, velocity_tau_s, params)
        P_pred = F @ P @ F.T + Q
        P_pred = 0.5 * (P_pred + P_pred.T)

        mask = dim_mask(kind)
        mask2 = mask[:, None] & mask[None, :]
        scale = jnp.where((kind == KIND_CAMERA_RANGE) & (jnp.arange(M_MAX) == 2), params.mono_var_scale, 1.0)
        R_eff = jnp.where(mask2, R * jnp.sqrt(scale)[:, None] * jnp.sqrt(scale)[None, :], eye_m)
        finite = jnp.all(jnp.where(mask, jnp.isfinite(z), True)) & jnp.all(jnp.where(mask2, jnp.isfinite(R), True)) & t_ok
        z_safe = jnp.where(mask & finite, z, 0.0)
        R_eff = jnp.where(finite, R_eff, eye_m)
        camera_row = kind != KIND_SONAR
        low_conf = valid & camera_row & (conf < min_confidence)
        # a less confident detection counts as a noisier one (weighted likelihood: R / c)
        if confidence_weighting:
            R_eff = jnp.where(camera_row & ~low_conf, R_eff / jnp.maximum(conf, 1e-3), R_eff)

        hx = h_fn(x_pred, kind, geometry)
        H = jax.jacfwd(h_fn)(x_pred, kind, geometry)
        H = jnp.where(mask[:, None], H, 0.0)
        y = z_safe - hx
        y = jnp.where((kind == KIND_SONAR) & (jnp.arange(M_MAX) == 1), wrap_angle(y), y)
        y = jnp.where(mask & finite, y, 0.0)
        S = H @ P_pred @ H.T + R_eff
        S = 0.5 * (S + S.T)
        L = jnp.linalg.cholesky(S)
        s_inv_y = cho_solve((L, True), y)
        nis = y @ s_inv_y
        dof = jnp.asarray(KIND_DIMS)[kind]
        threshold = gate[dof - 1]
        try_update = valid & finite & ~low_conf
        is_sonar = kind == KIND_SONAR
        sensor = jnp.where(is_sonar, 0, 1)
        # the off-fish component's covariance (the on-fish one's on sonar rows)
        ratio = jnp.where(camera_row, params.video_outlier_var_ratio, 1.0) if video_outliers else 1.0
        R_out = jnp.where(mask2, R_eff * ratio, eye_m)

        def innovation_cov(P_p, R_):
            S_ = H @ P_p @ H.T + R_
            return jnp.linalg.cholesky(0.5 * (S_ + S_.T)), 0.5 * (S_ + S_.T)

        if use_gate:
            # with the mixture the gate asks whether even the off-fish component explains the row
            nis_gate = y @ cho_solve((innovation_cov(P_pred, R_out)[0], True), y) if video_outliers else nis
            over = try_update & (nis_gate > threshold)
            limit = jnp.where(is_sonar, re_sonar, re_camera)
            reacq = over & (limit > 0) & (n_gated[sensor] + 1 >= limit)
            gated = over & ~reacq
            # Re-acquisition: inflate the prediction so that the row sits on the gate.
            alpha = jnp.where(reacq, nis_gate / threshold, 1.0)
            P_pred = P_pred * alpha
            L, S = innovation_cov(P_pred, R_eff)
            n_gated = jnp.where(try_update, n_gated.at[sensor].set(jnp.where(gated, n_gated[sensor] + 1, 0)), n_gated)
        else:
            gated = reacq = jnp.zeros((), bool)
        accept = try_update & ~gated
        log_2pi = jnp.log(2.0 * jnp.pi).astype(dtype)

        def kalman(L_, R_):
            # the Joseph-form update and the innovation log-likelihood for one component
            K = cho_solve((L_, True), H @ P_pred).T  # P Hᵀ S⁻¹ (S symmetric)
            ikh = eye_n - K @ H
            P_u = ikh @ P_pred @ ikh.T + K @ R_ @ K.T
            nis_ = y @ cho_solve((L_, True), y)
            ll_ = -0.5 * (nis_ + 2.0 * jnp.sum(jnp.log(jnp.diagonal(L_))) + dof * log_2pi)
            return x_pred + K @ y, 0.5 * (P_u + P_u.T), ll_

        x_upd, P_upd, ll = kalman(L, R_eff)
        if video_outliers:
            x_off, P_off, ll_off = kalman(innovation_cov(P_pred, R_out)[0], R_out)
            if video_outlier_clutter:
                # a row off the fish (another fish, weed) says nothing about where the fish is
                x_off, P_off = x_pred, P_pred
            # the off-fish prior of this camera row: a two-state Markov chain with stationary
            # probability ε and persistence ρ (ρ = 0: every row independent), predicted from
            # the last camera row's posterior π
            rho = params.video_outlier_persistence
            eps = jnp.where(camera_row, params.video_outlier_prob * (1.0 - rho) + rho * pi_off,
                            params.video_outlier_prob)
            eps = jnp.clip(eps, 1e-6, 1.0 - 1e-6)
            # posterior probability of the off-fish component (0 on sonar rows)
            w_off = jnp.where(camera_row, jax.nn.sigmoid(jnp.log(eps) + ll_off - jnp.log1p(-eps) - ll), 0.0)
            ll = jnp.where(camera_row, jnp.logaddexp(jnp.log1p(-eps) + ll, jnp.log(eps) + ll_off), ll)
            x_mix = (1.0 - w_off) * x_upd + w_off * x_off
            d_on, d_off = x_upd - x_mix, x_off - x_mix
            P_upd = ((1.0 - w_off) * (P_upd + jnp.outer(d_on, d_on)) + w_off * (P_off + jnp.outer(d_off, d_off)))
            x_upd, P_upd = x_mix, 0.5 * (P_upd + P_upd.T)
            # the chain's posterior: the update's weight where the row was applied, certainly
            # off where even the off-fish component failed the gate, the prior otherwise
            pi_off = jnp.where(camera_row, jnp.where(accept, w_off, jnp.where(gated, 1.0, eps)),
                               pi_off).astype(dtype)
        x_new = jnp.where(accept, x_upd, x_pred)
        P_new = jnp.where(accept, P_upd, P_pred)
        flags = (jnp.where(~valid, FLAG_INVALID, 0) | jnp.where(valid & ~finite, FLAG_NAN, 0)
                 | jnp.where(gated, FLAG_GATED, 0) | jnp.where(back, FLAG_CLOCK_BACKWARDS, 0)
                 | jnp.where(reacq, FLAG_REACQUIRED, 0)
                 | jnp.where(low_conf & finite, FLAG_LOW_CONFIDENCE, 0)).astype(jnp.int32)
        t_new = jnp.where(t_ok, t, t_clock).astype(dtype)
        out = FilterOutput(t_new, dt, F, x_pred, P_pred, x_new, P_new, y, S,
                           jnp.where(try_update, nis, 0.0), dof.astype(jnp.int32), kind, accept, flags,
                           jnp.where(accept, ll, 0.0))
        return (x_new, P_new, t_new, n_gated, pi_off), out

    conf = (jnp.ones(stream.times.shape, dtype) if stream.confidence is None
            else stream.confidence.astype(dtype))
    rows = (stream.times.astype(dtype), stream.kind, stream.z.astype(dtype), stream.R.astype(dtype),
            stream.valid, conf)
    final, out = jax.lax.scan(step, tuple(init), rows)
    return out if carry is None else (out, FilterCarry(*final))


@jax.jit
def rts_smooth(filtered: FilterOutput, n_rows: Int[Array, ""] | int | None = None) -> SmootherOutput:
    """Rauch–Tung–Striebel smoother over a ``FilterOutput`` (one reverse ``lax.scan``).

    For each row k (from the second-last back): C = P_k F_{k+1}ᵀ P_{k+1|k}⁻¹,
    x_k^s = x_k + C (x_{k+1}^s − x_{k+1|k}), P_k^s = P_k + C (P_{k+1}^s − P_{k+1|k}) Cᵀ, with
    F_{k+1} the transition the filter used into row k+1 (``FilterOutput.F``).

    ``n_rows``: the number of real rows when the stream was padded to a fixed length with
    trailing no-op rows (``measurements.pad_stream``; a traced value, so every recording of one
    padded length shares one compiled program). Row ``n_rows − 1`` is then the last: its
    smoothed state is its filtered one, exactly as without the padding, and the rows before it
    never see a padding row. None: every row is real.
    """
    def step(carry, inp):
        xs_next, Ps_next = carry
        x, P, x_pred_next, P_pred_next, F, last = inp
        C = jnp.linalg.solve(P_pred_next, F @ P).T  # P Fᵀ P_pred⁻¹ (P_pred symmetric)
        xs = x + C @ (xs_next - x_pred_next)
        Ps = P + C @ (Ps_next - P_pred_next) @ C.T
        Ps = 0.5 * (Ps + Ps.T)
        # the last real row (and the padding after it) start the recursion afresh
        xs = jnp.where(last, x, xs)
        Ps = jnp.where(last, P, Ps)
        return (xs, Ps), (xs, Ps)

    n = filtered.x.shape[0]
    k = jnp.arange(n - 1)
    last = (k >= n - 1) if n_rows is None else (k >= jnp.asarray(n_rows) - 1)
    inp = (filtered.x[:-1], filtered.P[:-1], filtered.x_pred[1:], filtered.P_pred[1:], filtered.F[1:],
           last)
    _, (xs, Ps) = jax.lax.scan(step, (filtered.x[-1], filtered.P[-1]), inp, reverse=True)
    return SmootherOutput(jnp.concatenate([xs, filtered.x[-1:]]), jnp.concatenate([Ps, filtered.P[-1:]]))


def _readout(x, geometry: SensorGeometry, model: str):
    # (p_b, v_b, range, bearing, depth) as one vector, for one Jacobian (eq. 5.13).
    p_b, v_b = state_to_body(x, geometry, model)
    p = body_to_sensor(p_b, geometry.camera)
    rbd = jnp.stack([jnp.sqrt(jnp.sum(p ** 2)), jnp.arctan2(p[1], p[0]), p[2], jnp.exp(x[SCALE_INDEX])])
    return jnp.concatenate([p_b, v_b, rbd])


@functools.partial(jax.jit, static_argnames=("n_frames", "max_valid_sd", "model"))
def frame_estimates(stream: MeasurementStream, filtered: FilterOutput, geometry: SensorGeometry,
                    state: SmootherOutput | None = None, *, n_frames: int,
                    max_valid_sd: float = 0.5, model: str = "cv") -> FrameEstimate:
    """Read the filter (or smoother) back per video frame.

    Args:
        stream: the stream that was filtered (its ``frame`` column maps rows to frames).
        filtered: ``ekf_filter``'s output.
        geometry: ``SensorGeometry`` (for range, bearing, depth relative to the camera).
        state: optional ``SmootherOutput`` to report instead of the filtered state.
        n_frames: F, the number of video frames (static).
        max_valid_sd: validity threshold on the largest position sd, m (static).
        model: the motion model the filter ran with (static).

    Returns:
        ``FrameEstimate`` (F frames); frames with no row get valid False and zeros. Covariances
        of everything derived from the state are first-order (J P Jᵀ, J by ``jax.jacfwd``).
    """
    n = stream.times.shape[0]
    x_all = filtered.x if state is None else state.x
    P_all = filtered.P if state is None else state.P
    target = jnp.where(stream.frame >= 0, stream.frame, n_frames)
    rows = jnp.full((n_frames,), -1, jnp.int32).at[target].set(jnp.arange(n, dtype=jnp.int32), mode="drop")
    has = rows >= 0
    r = jnp.maximum(rows, 0)
    x = x_all[r]
    P = P_all[r]
    # Sonar rows accepted since the previous frame's row: difference of a running count.
    sonar_acc = jnp.cumsum((filtered.accepted & (stream.kind == KIND_SONAR)).astype(jnp.int32))
    prev = jnp.concatenate([jnp.zeros(1, jnp.int32), sonar_acc[r][:-1]])
    sonar_new = (sonar_acc[r] - prev) > 0
    cam = filtered.accepted[r]
    mono = cam & (stream.kind[r] == KIND_CAMERA_RANGE)
    sensors = (jnp.where(cam, SENSOR_CAMERA, 0) | jnp.where(mono, SENSOR_MONO, 0)
               | jnp.where(sonar_new, SENSOR_SONAR, 0)).astype(jnp.int32)
    val, cov = jax.vmap(lambda xi, pi: propagate(lambda q: _readout(q, geometry, model), xi, pi))(x, P)
    sd = jnp.sqrt(jnp.maximum(jnp.diagonal(cov, axis1=1, axis2=2), 0.0))
    pos_cov = cov[:, :3, :3]
    finite = jnp.all(jnp.isfinite(val), axis=1) & jnp.all(jnp.isfinite(sd), axis=1)
    valid = has & finite & (jnp.max(sd[:, :3], axis=1) < max_valid_sd)
    def zero(a):
        return jnp.where(has.reshape((-1,) + (1,) * (a.ndim - 1)), a, 0.0)
    times = jnp.where(has, stream.times[r], jnp.nan)
    return FrameEstimate(times, zero(val[:, :3]), zero(pos_cov), zero(sd[:, :3]), zero(val[:, 3:6]),
                         zero(sd[:, 3:6]), zero(val[:, 6]), zero(val[:, 7]), zero(val[:, 8]),
                         zero(sd[:, 6]), zero(sd[:, 7]), zero(sd[:, 8]), jnp.where(has, sensors, 0), valid,
                         zero(val[:, 9]), zero(sd[:, 9]))


def robust_video_options(config) -> dict:
    """``ekf_filter``'s keyword arguments for a ``FusionConfig``'s video outlier mixture and
    heading anchor (its static switches)."""
    anchor = ((float(config.video_heading_anchor_length_m), float(config.video_heading_anchor_speed_mps))
              if config.video_heading_anchor else None)
    return {"video_outliers": bool(config.video_outlier_model), "heading_anchor": anchor,
            "video_outlier_clutter": bool(config.video_outlier_clutter)}



def filter_options(config) -> dict:
    """``ekf_filter``'s static keywords for a ``FusionConfig``: the one list ``run_ekf`` and the
    chunked pass (``chunked.run_ekf_chunked``) both pass, so a new option reaches both."""
    return dict(gate_probability=config.gate_probability, use_gate=config.use_gate, model=config.motion_model,
                velocity_tau_s=config.velocity_tau_s,
                reacquire_after=(config.reacquire_after_sonar, config.reacquire_after_camera),
                pixel_bias=config.pixel_bias, mono_bias=config.mono_bias,
                min_confidence=config.min_video_confidence,
                confidence_weighting=config.video_confidence_weighting, **robust_video_options(config))


def resolve_fusion_params(stream: MeasurementStream, geometry: SensorGeometry, config, params):
    """(config, params, stream) as ``run_ekf`` reads its ``config`` / ``params`` arguments: a
    ``FusionConfig`` given as ``params`` is the config; ``params`` given replace every row's
    variances; else the config's own."""
    if isinstance(params, FusionConfig):
        config, params = params, None
    config = FusionConfig() if config is None else config
    dtype = geometry.focal_px.dtype
    if params is None:
        params = params_from_config(config, dtype)
    else:
        params = FusionParams(*[jnp.asarray(v, dtype) for v in params])
        stream = apply_variances(stream, params)
    return config, params, stream

def run_ekf(stream: MeasurementStream, geometry: SensorGeometry, config=None, *, n_frames: int,
            smooth: bool = False, params: FusionParams | None = None, n_rows: int | None = None):
    """Filter (and optionally smooth) a stream with a ``FusionConfig``; per-frame estimates.

    Args:
        stream: ``MeasurementStream``.
        geometry: ``SensorGeometry``.
        config: ``FusionConfig`` (default: the defaults).
        n_frames: number of video frames (the stream's ``frame`` column indexes them).
        smooth: report the RTS-smoothed state (offline) instead of the filtered one (online).
        params: ``FusionParams`` (e.g. ``fit_variances(...).params``): they replace every row's
            variances (``measurements.apply_variances``) and the config's q. A ``FusionConfig`` here
            (what ``fishtrack.estimation_io.load_fusion_params`` returns) is used as ``config``.
            None: the stream's own R and the config's q and monocular scale.
        n_rows: the stream's real rows when it was padded (``measurements.pad_stream``) so that
            recordings of different lengths share one compiled program; None: all are real.
            The padding rows come after every real one, so the filter's real rows are those of
            the unpadded stream, and the smoother restarts at row ``n_rows - 1``.

    Returns:
        (FrameEstimate, FilterOutput, SmootherOutput or None). ``FrameEstimate.time`` is on
        the caller's clock (float64 numpy: the stream's ``time_origin_s`` added back); the
        per-row ``FilterOutput.times`` stay relative to that origin.

    Raises:
        ValueError: every frame's estimate is NaN, with the likely cause (clocks of video
            and sonar not aligned, non-finite inputs, where the state first became NaN).
    """
    config, params, stream = resolve_fusion_params(stream, geometry, config, params)
    model = config.motion_model
    x0, P0 = initial_state(geometry, config)
    out = ekf_filter(stream, geometry, params, x0, P0, **filter_options(config))
    sm = rts_smooth(out, n_rows) if smooth else None
    est = frame_estimates(stream, out, geometry, sm, n_frames=n_frames,
                          max_valid_sd=config.max_valid_position_sd_m, model=model)
    est = with_time_origin(est, stream.time_origin_s)
    require_finite_estimates(est, "run_ekf", lambda: _nan_cause(stream, out, sm))
    return est, out, sm


def with_time_origin(est: FrameEstimate, time_origin_s: float) -> FrameEstimate:
    """Per-frame times back on the caller's clock: relative float32 + origin, in float64."""
    return est._replace(time=np.asarray(est.time, np.float64) + float(time_origin_s))


def require_finite_estimates(est: FrameEstimate, who: str, cause, has=None) -> None:
    """Raise ``ValueError`` when no frame that has an estimate has a finite one.

    ``has``: (F,) bool, the frames with an estimate (default: a finite time). ``cause()``
    returns the explanation (called only then). A partly-NaN track is left to the caller's
    ``valid`` mask; an all-NaN one is always a bug or bad input, never a track.
    """
    has = np.isfinite(np.asarray(est.time)) if has is None else np.asarray(has, bool)
    if not has.any():
        return
    pos = np.asarray(est.position_b)[has]
    if np.isfinite(pos).all(axis=1).any():
        return
    raise ValueError(f"{who}: every estimate is NaN ({int(has.sum())} frames): {cause()}")


def _nan_cause(stream: MeasurementStream, out: FilterOutput, sm: SmootherOutput | None) -> str:
    t = np.asarray(stream.times, np.float64) + stream.time_origin_s
    kind = np.asarray(stream.kind)
    valid = np.asarray(stream.valid)
    why = []
    sonar = valid & (kind == KIND_SONAR) & np.isfinite(t)
    video = valid & (kind != KIND_SONAR) & np.isfinite(t)
    if sonar.any() and video.any():
        s0, s1, v0, v1 = t[sonar].min(), t[sonar].max(), t[video].min(), t[video].max()
        if s0 > v1 or s1 < v0:
            why.append(f"the sonar rows span {s0:.6g}..{s1:.6g} s but the video rows {v0:.6g}..{v1:.6g} s: "
                       "the two clocks are not aligned (a dive sets the offset in its metadata key "
                       "'sonar.time_offset_s', the sonar clock's reading at video time 0)")
    x = np.asarray(out.x)
    bad = ~np.isfinite(x).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        name = "sonar" if kind[k] == KIND_SONAR else "camera"
        why.append(f"the filtered state first became NaN at row {k} ({name}, time {t[k]:.6g} s, "
                   f"after a prediction over {float(np.asarray(out.dt)[k]):.6g} s)")
    elif sm is not None:
        why.append("the filter stayed finite but the RTS smoother did not (a near-singular "
                   "predicted covariance, typically after a very long gap between rows)")
    if not np.isfinite(np.asarray(stream.z)).all() or not np.isfinite(np.asarray(stream.R)).all():
        why.append("the stream holds non-finite measurement values or covariances")
    return "; ".join(why) if why else "no cause found in the stream (check the geometry and the config)"
