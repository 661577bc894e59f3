"""Synthetic camera + sonar measurements of a swimming fish with exact truth.

For the estimation tests and the lead's integration: a smooth trajectory of the fish relative
to the vehicle (sums of slow sinusoids: 1.1–1.6 m ahead, ±0.36 m to the side, ±0.16 m in
depth; range rate ≤ 0.07 m/s, as a vehicle that follows the fish keeps its range), video at 30 Hz (pixel position with Gaussian noise; a monocular range), and a sonar
that sweeps a 90° sector back and forth (4 s a sweep, pings every 1/30 s, half a video frame
after each frame, so the two clocks interleave) and reports one contact each time its beam
crosses the fish, at the ping's time, with Gaussian range and bearing noise about the truth.

Truth definitions are the project's: camera frame P_c, range = |P_c|, bearing =
atan2(Y_c, X_c), depth = Z_c; sonar ρ = |P_s|, φ = atan2(Y_s, X_s).

Monocular range modes:
* ``"features"``: tail length l = d·L_true/X_c and body-line width s = d·S_true/X_c with pixel
  noise σ_l, σ_s; the range and variance then come from ``scaling.monocular_range`` with the
  priors (L_true, S_true = the prior means unless ``fish_size_scale`` ≠ 1: a bias, as in a
  real dive with a fish of unknown size).
* ``"white"``: D = X_c + N(0, scale · var), var the propagated variance of the noise-free
  features; an exactly known white noise, for checking that fitting recovers ``scale``.

Trajectories: ``"smooth"`` (sums of slow sinusoids, above) or ``"turning"``: a figure eight in
the horizontal plane, two tangent circles of radius 0.25 m at a constant speed, the turn rate
switching between +ω and −ω each full circle (a fish circling in front of the vehicle; the
constant-turn model's case), with a slow depth sinusoid.

Correlated errors (optional, for the Gauss–Markov bias states): ``pixel_bias_sd`` /
``pixel_bias_tau_s`` add a stationary AR(1) bias per image axis to the pixel positions
(b_k+1 = e^(−Δt/τ) b_k + √(σ²(1 − e^(−2Δt/τ))) w_k on the frame clock), ``mono_bias_sd`` /
``mono_bias_tau_s`` an AR(1) log-range bias b_m with D ← D e^(−b_m). They are drawn from their own
random stream, so the other noise of a seed is the same with and without them.

Gross video errors (optional, for the two-component measurement model): with
``outlier_prob`` each frame's pixel error is, independently, drawn from a wider Gaussian
(``outlier_sd_px`` per axis) instead of ``pixel_sd``, from its own random stream (the frames
hit are ``truth_video_outlier``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from fishtrack.core.config import FishPrior, FusionConfig

__all__ = ["SyntheticDive", "simulate_dive", "smooth_trajectory", "turning_trajectory", "ar1"]


class SyntheticDive(NamedTuple):
    """Measurements and truth (numpy float64).

    Video (F frames): ``video_times``, ``video_xy`` (F, 2) noisy pixels (NaN where not
    visible), ``video_valid``, ``mono_range`` (F,), ``mono_range_var`` (F,), ``tail_px``,
    ``width_px``; truth ``truth_p_b`` (F, 3), ``truth_v_b`` (F, 3), ``truth_uv`` (F, 2),
    ``truth_range``, ``truth_bearing``, ``truth_depth`` (F,) relative to the camera.
    Sonar (C contacts): ``sonar_times``, ``sonar_range``, ``sonar_bearing``,
    ``sonar_truth_range``, ``sonar_truth_bearing``, ``sonar_range_sd``, ``sonar_bearing_sd``.
    Setup: ``focal_px``, ``cx``, ``cy``, ``camera_T``, ``sonar_T``, ``pixel_sd``.
    ``mono_range_var_pixel`` (F,): the pixel-noise part of ``mono_range_var`` (what the EKF,
    which carries the size prior as a state, takes; see ``scaling.MonocularRange``).
    ``truth_pixel_bias`` (F, 2), ``truth_mono_bias`` (F,): the AR(1) errors added (zeros when
    none were asked for).
    """

    video_times: np.ndarray
    video_xy: np.ndarray
    video_valid: np.ndarray
    mono_range: np.ndarray
    mono_range_var: np.ndarray
    tail_px: np.ndarray
    width_px: np.ndarray
    truth_p_b: np.ndarray
    truth_v_b: np.ndarray
    truth_uv: np.ndarray
    truth_range: np.ndarray
    truth_bearing: np.ndarray
    truth_depth: np.ndarray
    sonar_times: np.ndarray
    sonar_range: np.ndarray
    sonar_bearing: np.ndarray
    sonar_truth_range: np.ndarray
    sonar_truth_bearing: np.ndarray
    sonar_range_sd: float
    sonar_bearing_sd: float
    focal_px: float
    cx: float
    cy: float
    camera_T: tuple
    sonar_T: tuple
    pixel_sd: tuple
    mono_range_var_pixel: np.ndarray
    truth_pixel_bias: np.ndarray | None = None
    truth_mono_bias: np.ndarray | None = None
    truth_video_outlier: np.ndarray | None = None


def ar1(n: int, dt: float, sd: float, tau: float, rng) -> np.ndarray:
    """A stationary AR(1) (sampled first-order Gauss–Markov) sequence of length n, step dt,
    stationary sd ``sd`` and time constant ``tau``."""
    phi = math.exp(-dt / tau)
    w = rng.normal(size=n)
    out = np.empty(n)
    out[0] = sd * w[0]
    innov = sd * math.sqrt(1.0 - phi ** 2)
    for k in range(1, n):
        out[k] = phi * out[k - 1] + innov * w[k]
    return out


#: Figure-eight turning trajectory: circle radius (m), turn rate (rad/s), centre distance (m).
_TURN_RADIUS_M, _TURN_RATE, _TURN_X0_M = 0.25, 0.8, 1.3


def turning_trajectory(t, seed: int = 0):
    """Body-frame position and velocity of the figure eight (module docstring), (T, 3) each."""
    t = np.asarray(t, np.float64)
    r, w, x0 = _TURN_RADIUS_M, _TURN_RATE, _TURN_X0_M
    period = 2 * np.pi / w
    k = np.floor(t / period)
    sgn = np.where(np.mod(k, 2) == 0, 1.0, -1.0)  # + : turning to starboard (+Y)
    th = -sgn * np.pi / 2 + sgn * w * (t - k * period)
    ph = np.random.default_rng(seed + 7919).uniform(0, 2 * np.pi)
    p = np.stack([x0 + r * np.cos(th), sgn * r + r * np.sin(th),
                  0.05 + 0.08 * np.sin(2 * np.pi * t / 23.0 + ph)], axis=-1)
    v = np.stack([-r * sgn * w * np.sin(th), r * sgn * w * np.cos(th),
                  0.08 * 2 * np.pi / 23.0 * np.cos(2 * np.pi * t / 23.0 + ph)], axis=-1)
    return p, v


def smooth_trajectory(t, seed: int = 0):
    """Body-frame fish position and velocity at times t: (p (T, 3), v (T, 3)), analytic."""
    rng = np.random.default_rng(seed + 7919)
    ph = rng.uniform(0, 2 * np.pi, 6)
    # (amplitude m, period s, phase) per component; slow enough for a CV model.
    terms = [
        [(1.35, None, 0), (0.20, 31.0, ph[0]), (0.04, 9.0, ph[1])],
        [(0.0, None, 0), (0.28, 17.0, ph[2]), (0.08, 5.1, ph[3])],
        [(0.05, None, 0), (0.12, 29.0, ph[4]), (0.04, 6.7, ph[5])],
    ]
    t = np.asarray(t, np.float64)
    p = np.zeros(t.shape + (3,))
    v = np.zeros(t.shape + (3,))
    for i, comp in enumerate(terms):
        for a, period, phase in comp:
            if period is None:
                p[..., i] += a
            else:
                w = 2 * np.pi / period
                p[..., i] += a * np.sin(w * t + phase)
                v[..., i] += a * w * np.cos(w * t + phase)
    return p, v


def _triangle(k, n_half):
    # Position in [0, 1] of a ping-pong sweep, n_half pings per direction.
    m = np.mod(k, 2 * n_half)
    return np.where(m < n_half, m / n_half, 2 - m / n_half)


def simulate_dive(seconds: float = 60.0, seed: int = 0, *, video_hz: float = 30.0,
                  sweep_s: float = 4.0, sector_rad: float = math.pi / 2, width: int = 320,
                  height: int = 240, hfov_rad: float = math.radians(60.0),
                  camera_T=(0.20, 0.0, 0.05), sonar_T=(0.15, 0.0, -0.10),
                  pixel_sd=(2.0, 2.0), sonar_range_sd: float = 0.03,
                  sonar_bearing_sd: float = math.radians(1.5), mono: str = "features",
                  mono_var_scale: float = 1.0, fish_size_scale: float = 1.0,
                  tail_sd_px: float = 1.0, width_sd_px: float = 0.25,
                  tail_length_m: float = FishPrior.tail_length_m,
                  tail_length_var_m2: float = FishPrior.tail_length_var_m2,
                  body_width_m: float = 0.007, body_width_var_m2: float = 0.05e-4,
                  dropout: float = 0.0, trajectory: str = "smooth",
                  pixel_bias_sd=(0.0, 0.0), pixel_bias_tau_s: float = FusionConfig.pixel_bias_tau_s,
                  mono_bias_sd: float = 0.0, mono_bias_tau_s: float = FusionConfig.mono_bias_tau_s,
                  outlier_prob: float = 0.0, outlier_sd_px: float = 0.0) -> SyntheticDive:
    """Simulate a dive (see the module docstring).

    Args:
        seconds: duration.
        seed: random seed (trajectory phases and all noise).
        video_hz: frame rate.
        sweep_s: seconds per one-way sweep of the sonar sector.
        sector_rad: sonar sector width, centred ahead.
        width, height, hfov_rad: camera image size and horizontal field of view.
        camera_T, sonar_T: sensor translations in the body frame (unrotated mountings).
        pixel_sd: (σu, σv) of the video pixel noise.
        sonar_range_sd, sonar_bearing_sd: sonar noise.
        mono: "features" or "white" (see the module docstring).
        mono_var_scale: "white" mode: multiplier on the propagated variance of the noise.
        fish_size_scale: true fish size / prior mean ("features" mode).
        tail_sd_px, width_sd_px: pixel noise of the tail length and body-line width.
        tail_length_m ... body_width_var_m2: the priors (as ``FusionConfig``).
        dropout: probability that a frame misses the fish (besides leaving the image).
        trajectory: "smooth" or "turning" (module docstring).
        pixel_bias_sd, pixel_bias_tau_s: stationary sds (σ_bu, σ_bv) px and time constant s of
            the AR(1) pixel biases (0: none).
        mono_bias_sd, mono_bias_tau_s: the same for the monocular log-range bias.
        outlier_prob, outlier_sd_px: probability that a frame's pixel error is drawn with sd
            ``outlier_sd_px`` (both axes) instead of ``pixel_sd`` (0: never).

    Returns:
        ``SyntheticDive``.
    """
    if mono not in ("features", "white"):
        raise ValueError(f"simulate_dive: mono must be 'features' or 'white', got {mono!r}")
    trajectories = {"smooth": smooth_trajectory, "turning": turning_trajectory}
    if trajectory not in trajectories:
        raise ValueError(f"simulate_dive: trajectory must be one of {sorted(trajectories)}, got {trajectory!r}")
    path = trajectories[trajectory]
    rng = np.random.default_rng(seed)
    focal = (width / 2.0) / math.tan(hfov_rad / 2.0)
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    cam_t = np.asarray(camera_T, np.float64)
    son_t = np.asarray(sonar_T, np.float64)
    n = int(round(seconds * video_hz))
    vt = np.arange(n) / video_hz
    p_b, v_b = path(vt, seed)
    pc = p_b - cam_t
    uv = np.stack([cx + focal * pc[:, 1] / pc[:, 0], cy + focal * pc[:, 2] / pc[:, 0]], axis=1)
    visible = (uv[:, 0] >= 0) & (uv[:, 0] <= width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= height - 1)
    visible &= rng.uniform(size=n) >= dropout
    xy = uv + rng.normal(size=(n, 2)) * np.asarray(pixel_sd)
    # AR(1) errors from their own stream: the white noise of a seed stays the same.
    brng = np.random.default_rng([seed, 104729])
    pix_bias = np.zeros((n, 2))
    for i in range(2):
        if pixel_bias_sd[i] > 0:
            pix_bias[:, i] = ar1(n, 1.0 / video_hz, float(pixel_bias_sd[i]), pixel_bias_tau_s, brng)
    mono_bias = ar1(n, 1.0 / video_hz, mono_bias_sd, mono_bias_tau_s, brng) if mono_bias_sd > 0 else np.zeros(n)
    xy = xy + pix_bias
    orng = np.random.default_rng([seed, 130363])
    outlier = orng.uniform(size=n) < outlier_prob
    if outlier_prob > 0:
        xy = np.where(outlier[:, None], uv + pix_bias + orng.normal(size=(n, 2)) * outlier_sd_px, xy)
    xy[~visible] = np.nan

    # Monocular range (eq. 5.10–5.13), numpy float64 independent of the JAX code.
    l_true = focal * tail_length_m * fish_size_scale / pc[:, 0]
    s_true = focal * body_width_m * fish_size_scale / pc[:, 0]
    def propagated(l, s):
        d_t = focal * tail_length_m / l
        d_b = focal * body_width_m / s
        var_t = d_t ** 2 * (tail_length_var_m2 / tail_length_m ** 2 + tail_sd_px ** 2 / l ** 2)
        var_b = d_b ** 2 * (body_width_var_m2 / body_width_m ** 2 + width_sd_px ** 2 / s ** 2)
        k = var_t / (var_t + var_b)
        pix = (1 - k) ** 2 * d_t ** 2 * tail_sd_px ** 2 / l ** 2 + k ** 2 * d_b ** 2 * width_sd_px ** 2 / s ** 2
        return d_t + k * (d_b - d_t), var_t * var_b / (var_t + var_b), pix
    if mono == "features":
        l_meas = l_true + rng.normal(size=n) * tail_sd_px
        s_meas = np.maximum(s_true + rng.normal(size=n) * width_sd_px, 0.05)
        mono_d, mono_var, mono_pix = propagated(l_meas, s_meas)
    else:
        l_meas, s_meas = l_true, s_true
        _, mono_var, _ = propagated(l_true, s_true)
        mono_d = pc[:, 0] + rng.normal(size=n) * np.sqrt(mono_var_scale * mono_var)
        mono_pix = mono_var  # white mode: all of the noise is per frame
    mono_d = np.where(visible, mono_d * np.exp(-mono_bias), np.nan)
    mono_var = np.where(visible, mono_var, np.nan)
    mono_pix = np.where(visible, mono_pix, np.nan)

    # Sonar: pings half a frame after each video frame, sweeping ping-pong across the sector.
    n_half = int(round(sweep_s * video_hz))
    k = np.arange(n)
    ping_t = (k + 0.5) / video_hz
    beam = -sector_rad / 2 + sector_rad * _triangle(k, n_half)
    ps, _ = path(ping_t, seed)
    ps = ps - son_t
    phi = np.arctan2(ps[:, 1], ps[:, 0])
    rho = np.linalg.norm(ps, axis=1)
    diff = beam - phi
    cross = np.nonzero(np.sign(diff[1:]) != np.sign(diff[:-1]))[0]
    # The ping of each crossing nearer to the fish's bearing.
    idx = np.where(np.abs(diff[cross]) <= np.abs(diff[cross + 1]), cross, cross + 1)
    idx = np.unique(idx)
    st = ping_t[idx]
    s_rho = rho[idx] + rng.normal(size=idx.size) * sonar_range_sd
    s_phi = phi[idx] + rng.normal(size=idx.size) * sonar_bearing_sd

    rng_true = np.linalg.norm(pc, axis=1)
    return SyntheticDive(vt, xy, visible, mono_d, mono_var, np.where(visible, l_meas, np.nan),
                         np.where(visible, s_meas, np.nan), p_b, v_b, uv, rng_true,
                         np.arctan2(pc[:, 1], pc[:, 0]), pc[:, 2], st, s_rho, s_phi, rho[idx],
                         phi[idx], float(sonar_range_sd), float(sonar_bearing_sd), float(focal), cx, cy,
                         tuple(camera_T), tuple(sonar_T), tuple(pixel_sd), mono_pix, pix_bias, mono_bias,
                         outlier & visible)
